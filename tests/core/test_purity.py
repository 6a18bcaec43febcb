"""The core does no I/O: it imports no sockets, asyncio, zenoh or pymavlink."""

import ast
import subprocess
import sys
from pathlib import Path

import shiner_uav.core

FORBIDDEN = {"socket", "asyncio", "zenoh", "pymavlink", "mavsdk", "selectors", "threading", "subprocess"}


def test_core_sources_import_nothing_that_does_io():
    for path in Path(shiner_uav.core.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert name.split(".")[0] not in FORBIDDEN, f"{path.name} imports {name}"


def test_importing_core_and_simulator_loads_no_network_stack():
    # scipy itself pulls in the socket module through the standard library,
    # so this checks the network and event-loop libraries only.
    code = (
        "import sys\n"
        "import shiner_uav.core.rule, shiner_uav.core.fields, shiner_uav.core.neighbours\n"
        "import shiner_uav.core.geodesy, shiner_uav.core.randomness, shiner_uav.sim.simulator\n"
        "print(','.join(m for m in ('asyncio', 'zenoh', 'pymavlink', 'mavsdk') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
