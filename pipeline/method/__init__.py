"""The paper's method: which baked views each tree needs (demand), the view
textures and their synthesis, the per-pixel view blend, and the light.
"""
