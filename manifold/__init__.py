"""Manifold: EM-PCA, the shape+velocity matrix G, the task space Y and its structure."""
