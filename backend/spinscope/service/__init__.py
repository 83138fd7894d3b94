"""The spinscope service: API, job queue, storage, camera rigs (see server.py)."""
