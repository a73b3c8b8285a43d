"""Shading stage: Dr.Jit kernels of the local model (docs/design.md §5)."""
