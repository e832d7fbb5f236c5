"""Test helper: edit a parsed JSON document in place by a dotted path (list items by index)."""

#: Pass as the value to delete the key instead of setting it.
DELETE = object()


def set_path(d, path: str, value) -> None:
    """d["a"]["b"][0] = value for path "a.b.0" (or delete it when value is DELETE)."""
    keys = path.split(".")
    for k in keys[:-1]:
        d = d[int(k)] if isinstance(d, list) else d[k]
    last = keys[-1]
    if value is DELETE:
        del d[last]
    elif isinstance(d, list):
        d[int(last)] = value
    else:
        d[last] = value
