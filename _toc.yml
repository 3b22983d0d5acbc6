# Jupyter Book 1.x table of contents (tests/test_notebooks.py checks it lists every chapter and page).
format: jb-book
root: book/00_introduction
parts:
  - caption: Background
    chapters:
      - file: book/01_epipolar_geometry
      - file: book/02_scenes_and_datasets
      - file: book/03_models_and_hooks
  - caption: Experiments
    chapters:
      - file: book/04_probing
      - file: book/05_attention_correspondence
      - file: book/06_attention_knockout
      - file: book/07_learned_priors
  - caption: Real models
    chapters:
      - file: book/08_real_checkpoints
  - caption: Beyond the study
    chapters:
      - file: book/09_emergence
      - file: book/10_causal_ladder
      - file: book/11_heads_as_matchers
      - file: book/12_trifocal_probing
  - caption: For teachers
    chapters:
      - file: book/teaching
