#!/usr/bin/env bash
# Extracts the C++ and Python examples from README.md (between `<!-- example:cpp -->` or
# `<!-- example:python -->` and `<!-- /example -->`, inside a fenced block), builds the C++ one against
# the build tree's libcrmap and runs both with Debian's /usr/bin/python3 and the build's module. Each
# example checks its own results (free space before the wall, the wall occupied, the reloaded map
# equal) and exits non-zero otherwise, so this passes only when the README's code really works.
# Usage: run_examples.sh BUILD_DIR
set -euo pipefail
build=$(cd "$1" && pwd)
src=$(cd "$(dirname "$0")/../.." && pwd)
work=$(mktemp -d /tmp/crmap-readme-XXXXXX)
trap 'rm -rf "$work"' EXIT

# Prints the fenced code between the markers of one example; fails if the example is missing.
extract() {
    awk -v tag="<!-- example:$1 -->" '
        $0 == tag { inside = 1; next }
        inside && $0 == "<!-- /example -->" { found = 1; exit }
        inside && /^```/ { next }
        inside { print }
        END { exit found ? 0 : 1 }' "$src/README.md"
}

extract cpp > "$work/example.cpp" || { echo "README.md has no complete <!-- example:cpp --> block" >&2; exit 1; }
extract python > "$work/example.py" || { echo "README.md has no complete <!-- example:python --> block" >&2; exit 1; }

libdir="$build/lib"
test -f "$libdir/libcrmap.so" || { echo "no libcrmap.so in $libdir" >&2; exit 1; }
# The example uses Eigen and PCL types (Debian libeigen3-dev, libpcl-dev; header-only adapters).
g++ -std=c++17 -O1 -Wall -Wextra -Werror \
    -I"$src/engine/include" -I"$src/kernels/include" -I"$src/sensors/include" \
    $(pkg-config --cflags eigen3 pcl_common) \
    -o "$work/example" "$work/example.cpp" -L"$libdir" -lcrmap -lpcl_common -Wl,-rpath,"$libdir"
(cd "$work" && ./example)
echo "readme_examples: the C++ example built and ran"

test -d "$build/python/crmap" || { echo "no Python module under $build/python" >&2; exit 1; }
(cd "$work" && rm -f map.vdb && PYTHONPATH="$build/python" /usr/bin/python3 example.py)
echo "readme_examples: the Python example ran"
