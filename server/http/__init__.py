"""HTTP: auth, the API, map files, pages and revision routes."""
