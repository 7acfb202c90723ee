"""How many inputs each property test generates.

``LIPCAP_FUZZ_SCALE=20 pytest tests/...`` multiplies every property test's
examples (the suite's own counts are sized for CI); the figures in
``docs/reliability.md`` were measured that way.
"""

import os


def examples(n: int) -> int:
    """``n`` examples, times ``LIPCAP_FUZZ_SCALE`` (default 1)."""
    return max(1, int(round(n * float(os.environ.get("LIPCAP_FUZZ_SCALE", "1")))))
