"""Run every benchmark and rewrite docs/benchmarks.md: ``python -m benchmarks.run``."""

from benchmarks import tabular


def main() -> None:
    tabular.main([])


if __name__ == "__main__":
    main()
