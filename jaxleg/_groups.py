"""Configurations grouped by meaning whose single fields can still be set by their own names."""

from __future__ import annotations

from typing import Callable, NamedTuple


def flat_fields(groups: dict[str, type]) -> dict[str, str]:
    """{field: group} for groups {group: NamedTuple type}: each field's name is unique across them."""
    return {field: group for group, kind in groups.items() for field in kind._fields}


def replace_grouped(tree: NamedTuple, flat: dict[str, str], overrides: dict, convert: Callable | None = None):
    """tree with whole groups or top-level fields (by their names) and single fields of a group (by theirs)
    replaced; ``convert(new, old)`` adapts a single field's value. ValueError naming an unknown name."""
    changes = {}
    for name, value in overrides.items():
        if name in tree._fields:
            changes[name] = value
        elif name in flat:
            group = changes.get(flat[name], getattr(tree, flat[name]))
            value = convert(value, getattr(group, name)) if convert is not None else value
            changes[flat[name]] = group._replace(**{name: value})
        else:
            raise ValueError(f"{type(tree).__name__}.{name}: no such setting; expected one of "
                             f"{tree._fields + tuple(flat)}")
    return tree._replace(**changes)
