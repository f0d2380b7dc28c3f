"""``python -m mapfilter``: the installed ``mapfilter`` command line.

The command line sits at the top of the data flow (``evaluation``), above this
package, so it is found through the console-script entry point the project
installs (``pyproject.toml``), not imported from here.
"""

import sys
from importlib.metadata import entry_points


def _command_line():
    found = entry_points(group="console_scripts", name="mapfilter")
    if not found:
        sys.exit("python -m mapfilter: the mapfilter command line is not installed (pip install -e .)")
    return next(iter(found)).load()


raise SystemExit(_command_line()())
