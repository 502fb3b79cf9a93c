"""Files: EXR through OpenImageIO, the bake cache and its layers, frame specs,
OpenVDB, and the safe-write rules every output follows.
"""
