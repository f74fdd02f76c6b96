"""Packaged parameter and scenario files (installed as maglev_ctrl._models)."""
