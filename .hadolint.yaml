# Ubuntu/deadsnakes package versions move with security updates; pinning them breaks rebuilds.
ignored:
  - DL3008
