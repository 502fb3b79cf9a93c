"""Renderers as libraries: what the delegate, stage and job plugins share.

volume: the reference volume renderer (the volume delegate's frames, the
bake's views, the trees the impostor and auto delegates volume-render).
"""
