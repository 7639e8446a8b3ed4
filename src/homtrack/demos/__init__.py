"""Demos run by ``homtrack demo NAME``."""
