# Table of contents (Jupyter Book 1). Chapters are added as the study grows.
format: jb-book
root: index
