"""Every figure and widget of the book (matplotlib, ipywidgets, static HTML explorers); the
experiments they draw live in :mod:`helpers.experiments`.

    scoring        cameras, epipolar lines, training logs, the model table   (chapters 3, 8)
    attention      head heatmaps, layer curves, patch attention, the kernel explorer (chapter 5)
    knockout       knockout bars, per-pair scatter, the localities       (chapter 6)
    emergence      onsets and series over training                       (chapter 9)
    ladder         the causal ladder's bars and sweeps                   (chapter 10)
    head_matching  pre/post-softmax, mutual matches, matches on images   (chapter 11)
    explorers      epipolar and attention explorers that work in the static HTML, without a kernel
    widgets        their shared HTML / SVG / JavaScript
"""
