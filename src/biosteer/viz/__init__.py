"""Figures (matplotlib, Agg backend, imported lazily)."""
