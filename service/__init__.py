"""The gRPC estimation service."""
