"""Files: versioned checkpoints, atomic writes, the restricted loader and provenance.
"""
