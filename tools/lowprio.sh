#!/usr/bin/env bash
# Run a command at the lowest CPU priority: nice 19, in a session of its own whose autogroup is at
# nice 19 too, so that it takes only the CPU time that nothing else wants.
#
#   nohup bash tools/lowprio.sh COMMAND [ARGS...] > LOG 2>&1 &
#
# Why the autogroup: with autogroup scheduling (the default of Debian's kernels,
# /proc/sys/kernel/sched_autogroup_enabled = 1) the scheduler shares the cores between sessions
# first, and nice orders processes only inside one session. A long run started with setsid, or
# from another terminal, then takes an equal share of the cores with the shell's builds and tests,
# at nice 19 or not. Measured in session 19 (2-core machine, two one-thread studies running): a
# one-thread lib test took 1.74 s of wall time beside studies at nice 19 in sessions at autogroup
# nice 0, 0.95 s once their autogroups were at nice 19, and 0.67 s with the studies stopped.
# Where the shell is a process-group leader, setsid forks: find the run's pid with pgrep.
set -euo pipefail
[ $# -gt 0 ] || { echo "usage: bash tools/lowprio.sh COMMAND [ARGS...]" >&2; exit 2; }
# (an autogroup that cannot be set, on a kernel without them, leaves plain nice 19)
exec setsid bash -c 'echo 19 > /proc/self/autogroup 2>/dev/null || true; exec nice -n 19 "$@"' lowprio "$@"
