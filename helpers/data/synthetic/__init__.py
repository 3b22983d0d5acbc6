"""Synthetic data: the ray-cast scenes of the study and the organism's training stream.

    render    trimesh + embree ray caster: RGB, depth, normals, ids, shadows, lighting
    assets    procedural stand-ins for ShapeNet categories
    scenes    camera configurations, scene specs, pair and triplet rendering, splits' specs
    splits    the study's splits, rendered or read from make_synthetic.py's folders
    study     the test pairs chapters 5 and 6 use
    semantic  keypoint pairs across instances of a category (the semantic-matching control)
    stream    the organism's training stream (analytic scenes, fast on a CPU)
"""
