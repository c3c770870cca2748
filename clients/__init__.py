"""The Python client library, the command line and the front end."""
