"""Synthesis: Markov paths on the manifold's states and the inverse map to meshes."""
