"""Neighbour search: exact K nearest neighbours (ties by index) and communication graphs."""

from biosteer.neighbours.graph import communication_groups, spatial_clusters
from biosteer.neighbours.knn import check_k, knn

__all__ = ["check_k", "communication_groups", "knn", "spatial_clusters"]
