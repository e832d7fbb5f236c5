"""Every name re-exported from socdiff_jax resolves to the object its module defines."""
import importlib

import socdiff_jax


def test_every_export_resolves():
    for name, module in socdiff_jax._EXPORTS.items():
        assert getattr(socdiff_jax, name) is getattr(importlib.import_module(module), name), name


def test_unknown_name_raises():
    try:
        socdiff_jax.no_such_thing
    except AttributeError as exc:
        assert "no_such_thing" in str(exc)
    else:
        raise AssertionError("expected AttributeError")
