# Ubuntu/deadsnakes package versions move with security updates; pinning them breaks rebuilds.
ignored:
  - DL3008
# DL3013: the one pip install is the project itself; its dependencies' ranges live in pyproject.toml.
  - DL3013
