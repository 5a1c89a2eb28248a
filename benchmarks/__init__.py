"""promplan benchmarks: ``python -m benchmarks [NAME ...]`` prints the tables.

Each ``bench_<name>.py`` module defines ``main(quick: bool = False) -> None`` that
prints one or more markdown tables with :func:`benchmarks.common.print_table`.
Workloads follow ``shared/design/workloads.md``; timings are medians of at least 7
runs after a warm-up (``benchmarks.common.median_time``); peers run in the same
process when installed, and their column is skipped when not.
"""
