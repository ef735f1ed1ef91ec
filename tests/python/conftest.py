import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def data_dir() -> pathlib.Path:
    """The real data: $CRMAP_DATA, else ../shared/data beside the checkout."""
    env = os.environ.get("CRMAP_DATA")
    return pathlib.Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture
def hku_dir():
    d = data_dir() / "lidar3d_hku1"
    if not d.is_dir():
        pytest.skip(f"real data not found at {d} (set CRMAP_DATA)")
    return d


@pytest.fixture
def crmap_tool():
    """The crmap executable of this build: $CRMAP_TOOL, else build/bin/crmap."""
    tool = pathlib.Path(os.environ.get("CRMAP_TOOL", REPO / "build" / "bin" / "crmap"))
    if not tool.exists():
        pytest.fail(f"crmap tool not built at {tool}")
    return tool
