"""A process for scripts/launch_local.py to start (tests/test_multihost.py::
test_launch_local_prefixes_output_and_stops_all_on_the_first_failure).

Prints its arguments to stdout and a line to stderr; process 1 then fails with exit status 7, process 0 runs
until the launcher stops it."""

import sys
import time

i = int(sys.argv[sys.argv.index("--process-id") + 1])
print(" ".join(sys.argv[1:]), flush=True)
print(f"to stderr {i}", file=sys.stderr, flush=True)
if i == 1:
    sys.exit(7)
while True:  # process 0 runs until the launcher stops it
    time.sleep(1)
