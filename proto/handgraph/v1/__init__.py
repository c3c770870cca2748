"""The handgraph.v1 wire schema: generated stubs and their conversion to domain objects (convert.py); see proto/README.md."""
