"""fusemap engine: frame types, camera model, tracking, TSDF map, fusion, evaluation.

Never imports app, web, drivers, FastAPI, viser or pyserial.
"""
