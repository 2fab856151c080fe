"""What the determinism and resume tests compare: a run's log without its wall-clock column."""


def metric_rows(path, name="metrics.csv"):
    """The rows of ``path/name`` as lists of strings, the ``wall_time`` column left out."""
    rows = (path / name).read_text().splitlines()
    wall = rows[0].split(",").index("wall_time")
    return [[v for i, v in enumerate(r.split(",")) if i != wall] for r in rows]
