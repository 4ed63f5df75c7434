"""Evaluation: image, region and geometry metrics, binning by expression/pose, reports.

Every metric is a pure function on numpy arrays (torch tensors are accepted and
converted); bad input raises ImavatarError naming the argument.
"""
