# Jupyter Book 1 (Sphinx). Build: jupyter-book build book/   (HTML in book/_build/html/)
# It only renders what the study already produced: notebooks are executed by
# `python -m ccrlib.study`, never by the book.
title: "Constraint-aware PINNs for a co-manipulative continuum robot"
author: Study authors
only_build_toc_files: true
execute:
  execute_notebooks: "off"
exclude_patterns: [_build, "**.ipynb_checkpoints"]
sphinx:
  config:
    html_show_copyright: false
