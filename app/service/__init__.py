"""The appliance service: FastAPI on uvicorn, a thin shell over ``app.sessions`` and the engine.

``main.create_app`` only wires routers (``routes/<resource>.py``); the session manager, the live
view and the metrics are built in the app's lifespan and reach routes through ``deps``.
"""
