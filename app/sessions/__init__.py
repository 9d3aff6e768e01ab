"""Sessions: runs of the mapping pipeline over a source, live or recorded, that the service,
the events stream, the live view and the store on disk watch at once.

``SessionManager`` (manager.py) owns the sessions, the concurrency limit and the data dir;
each ``Session`` (session.py) runs its pipeline on a worker thread (worker.py) fed through bounded
queues (feed.py) from a source opened by URL (sources.py), publishes what it computes on an
``EventBus`` (events.py) and keeps it in a ``SessionStore`` folder (store.py).
"""
