"""The scene as Sylva reads and writes it: opening stages, the inert scene
records the delegates render, volume fields and tree assets, authoring.
"""
