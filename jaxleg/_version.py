"""jaxleg's version, pinned in every Monte Carlo folder's config.json."""

__version__ = "0.2.0"
