"""Shading stage: Dr.Jit kernels of the local model (design.md §5)."""
