"""What a user runs: each command's job (render, bake, emit, compare, cluster,
preview) and the shot that holds a render's loaded state between frames.
"""
