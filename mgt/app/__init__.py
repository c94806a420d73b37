"""`mgt app`: a local web page from a photo or video to a 3D avatar (FastAPI + uvicorn; the `app` extra)."""
