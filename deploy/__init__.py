"""Deployment: the Zenoh router, the process supervisor, the ``nao-home`` command and run metrics."""
