"""Sylva's built-in plugins: each subfolder is one plugin, declared as data in
its plugInfo.json and imported only when looked up (see sylva.registry)."""
