"""Benchmarks and evaluation scripts (may import anything of mrmap)."""
