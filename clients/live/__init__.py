"""Live capture: camera sources, frame sets, a causal front end and live 3D (docs/live.md)."""
