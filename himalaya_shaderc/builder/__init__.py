"""Building a tree: plan the shaders, serve them from the index and cache, compile the rest
in worker processes, and reconcile the output folder."""
