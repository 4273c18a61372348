"""Shipped model files (TOML), installed as barrel_ocp.models."""
