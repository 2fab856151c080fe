"""A stand-in for a student's function in the hook tests: the reference, counted by name."""

from collections.abc import Callable


def counting(calls: dict[str, int]) -> Callable[[Callable], Callable]:
    """``counted = counting(calls)``; ``counted(fn)`` calls ``fn`` and adds 1 to ``calls[fn.__name__]``."""

    def counted(fn: Callable) -> Callable:
        def wrapper(*args, **kwargs):
            calls[fn.__name__] = calls.get(fn.__name__, 0) + 1
            return fn(*args, **kwargs)
        return wrapper

    return counted
