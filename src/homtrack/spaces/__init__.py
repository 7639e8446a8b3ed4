"""Homogeneous Riemannian manifolds: action, origin, reductive split, metric."""

from homtrack.spaces import sphere

__all__ = ["sphere"]
