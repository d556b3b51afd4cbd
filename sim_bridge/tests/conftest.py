from __future__ import annotations

from collections.abc import Iterator

import pytest

from sim_bridge.bridge import Bridge, BridgeConfig


@pytest.fixture(scope="session")
def bridge() -> Iterator[Bridge]:
    """One small-image bridge for the whole session (robot loading is the slow part)."""
    b = Bridge(BridgeConfig(width=160, height=90, occupancy=False))
    yield b
    b.close()
