"""Tests run in float64 (JAX's x64 switched on here, never by the library)."""

import os

import jax

jax.config.update("jax_enable_x64", os.environ.get("JAXLEG_X64", "1") == "1")


def pytest_collection_modifyitems(items):
    # The notebooks take longest: start them first, so that the two xdist workers finish together.
    items.sort(key=lambda item: "test_notebooks" not in item.nodeid)
