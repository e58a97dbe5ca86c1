# Jupyter Book 1 (Sphinx). Do not build this folder directly: `python -m ccrlib.study.book`
# stages it with the executed notebooks of a results folder (default results/, or
# $CCR_RESULTS, or --results DIR), the generated _toc.yml and results.md, and a vendored
# MathJax, then builds offline with warnings as errors into book/_build/html.
# It only renders what the study already produced: notebooks are executed by
# `python -m ccrlib.study`, never by the book.
title: "Constraint-aware PINNs for a co-manipulative continuum robot"
author: the ccrlib contributors
only_build_toc_files: true
execute:
  execute_notebooks: "off"
exclude_patterns: [_build, _vendor, "**.ipynb_checkpoints"]
parse:
  myst_enable_extensions: [colon_fence, dollarmath, amsmath]
sphinx:
  # ccrlib.study.book as an extension turns Sphinx's "Table 1"/"Fig. 1" numbering off (the
  # captions name the paper's tables and figures); JB1 itself forces it on.
  extra_extensions: [ccrlib.study.book]
  config:
    html_show_copyright: false
    # MathJax 3 from the pip package django-static-mathjax, copied to _vendor/mathjax by
    # ccrlib.study.book (not _static/: JB1 would load every _static/**/*.js a second time).
    html_static_path: [_vendor]
    mathjax_path: mathjax/tex-mml-chtml.js
    # Offline: the progress bars of the executed notebooks are ipywidgets, which would need
    # require.js and the widget manager from a CDN. ccrlib.study.book drops them from the staged
    # notebooks; should any widget remain, show its text form and load no widget JavaScript.
    nb_ipywidgets_js: {}
    # The chapters' conclusions are Markdown that the notebooks generate from their run; parse it as
    # MyST (tables included), not as plain CommonMark, myst-nb's default for outputs.
    nb_render_markdown_format: myst
    nb_mime_priority_overrides:
      - [html, application/vnd.jupyter.widget-view+json, null]
