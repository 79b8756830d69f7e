"""Experiments of the paper that run as one Python function (the toy stitching CMDP)."""
