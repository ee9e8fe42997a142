#!/bin/sh
# Job status for the cluster-generic executor test: status.sh JOBID -> running|success|failed
set -eu
rc_file="logs/cluster/$1.rc"
if [ ! -f "$rc_file" ]; then
    echo running
elif [ "$(cat "$rc_file")" = 0 ]; then
    echo success
else
    echo failed
fi
