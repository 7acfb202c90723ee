"""``lipcap bench disparity``: the photograph preset against a tuned StereoSGBM (capture/bench_disparity.py)."""

from __future__ import annotations

from capture.bench_disparity import register_bench

__all__ = ["register_bench"]
