"""Zenoh's key-expression matching for the in-memory bus: `*` is exactly one chunk,
`**` any number of chunks, including none. Partial-chunk wildcards (`$*`) and the
other DSL forms are refused rather than half-supported."""

from functools import lru_cache


def validate(expr: str, *, wildcards: bool) -> None:
    """Raise ValueError where zenoh would refuse the expression (or where a concrete
    key is needed and the expression has wildcards)."""
    for chunk in expr.split("/"):
        if not chunk:
            raise ValueError(f"{expr!r}: empty chunks and leading or trailing slashes")
        if chunk in ("*", "**"):
            if not wildcards:
                raise ValueError(f"{expr!r}: a concrete key has no wildcards")
        elif any(c in chunk for c in "*$?#"):
            raise ValueError(f"{expr!r}: {chunk!r} is not a plain chunk")


def matches(expr: str, key: str) -> bool:
    """Whether the concrete `key` lies in the set that `expr` denotes."""
    return _match(tuple(expr.split("/")), tuple(key.split("/")))


@lru_cache(maxsize=4096)
def _match(pattern: tuple[str, ...], key: tuple[str, ...]) -> bool:
    if not pattern:
        return not key
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, key[i:]) for i in range(len(key) + 1))
    return bool(key) and head in ("*", key[0]) and _match(rest, key[1:])
