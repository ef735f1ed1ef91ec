import os
import pathlib

import pytest

import crmap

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


def octomap_missing():
    """Why this build cannot read or write .bt files (OctoMap, an optional peer: CRMAP_WITH_OCTOMAP), or
    None when it can. Asked of the library itself: without OctoMap import_bt raises BackendError before
    it looks at the file; with it, a path that does not exist is an IoError."""
    try:
        crmap.import_bt("/nonexistent/crmap-octomap-probe.bt")
    except crmap.BackendError as e:
        return str(e)
    except crmap.Error:
        return None
    return None


def need_octomap():
    """Skips the calling test, with the library's reason, in a build without OctoMap."""
    why = octomap_missing()
    if why is not None:
        pytest.skip(f"built without OctoMap: {why}")
