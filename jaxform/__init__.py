"""jaxform: safe multi-agent formation navigation (Dawood et al., RA-L 2025) in JAX."""

__version__ = "0.1.0"
