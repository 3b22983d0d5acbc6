# Jupyter Book 1.x table of contents (tests/test_notebooks.py checks it lists every chapter).
format: jb-book
root: book/00_introduction
