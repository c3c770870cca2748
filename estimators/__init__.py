"""Pure geometry and factor graphs: no gRPC, no generated stubs."""
