# Jupyter Book 1.x configuration. The book is built from notebooks that scripts/run_book.py has
# already executed with papermill, so Jupyter Book never executes anything itself.
title: Geometry inside feed-forward 3D reconstruction transformers
author: The book's authors
copyright: "2026"
only_build_toc_files: true
execute:
  execute_notebooks: "off"
parse:
  myst_enable_extensions:
    - dollarmath
    - amsmath
    - colon_fence
html:
  use_repository_button: false
  home_page_in_navbar: true
sphinx:
  config:
    # MathJax ships with the book (scripts/run_book.py copies it into _static/mathjax): formulas render
    # on a machine with no network. A relative path is relative to the built _static folder.
    mathjax_path: mathjax/tex-chtml.js
    html_show_copyright: false
    suppress_warnings: ["mystnb.unknown_mime_type"]
