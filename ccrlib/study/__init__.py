"""The study: the notebook runner (``python -m ccrlib.study``), profiles, tables, plots, benchmarks,
the results page and the book. Builds on everything else; nothing imports it."""
