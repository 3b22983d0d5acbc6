"""Datasets in one pair format (see CONTRIBUTING.md, "Pair format"): synthetic scenes and real loaders."""
