"""Tests run in float64 (JAX's x64 switched on here, never by the library)."""

import os

import jax

jax.config.update("jax_enable_x64", os.environ.get("JAXLEG_X64", "1") == "1")
