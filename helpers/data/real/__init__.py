"""Real data in the pair format.

    views       calibrated view sets: COLMAP models, DTU (MVSNet layout), square windows, angle bins
    middlebury  the Middlebury multi-view sets (temple, dino) and their calibration files
    motorcycle  scikit-image's Middlebury 2014 motorcycle pair (disparity: dense correspondences)
    folders     any converted pair folder for the chapters' DATA (load_pairs, data_kind, angle bins)
    spair       SPair-71k keypoint pairs
"""
