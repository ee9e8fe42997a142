#!/bin/sh
# A stand-in for sbatch/qsub for the cluster-generic executor test:
#   submit.sh NAME JOBSCRIPT   ->  prints a job id, runs the job script in the background
# The job's output goes to logs/cluster/<id>.out and its exit status to logs/cluster/<id>.rc,
# which status.sh reads. Paths are relative to the workflow's working directory.
set -eu
name=$1
jobscript=$2
queue=logs/cluster
mkdir -p "$queue"
id="$name.$$.$(date +%s%N)"
# Detach fully (no shared stdout) so that the submitting snakemake gets the id at once.
nohup sh -c 'sh "$1" > "$2.out" 2>&1; echo $? > "$2.rc.part"; mv "$2.rc.part" "$2.rc"' \
    job "$jobscript" "$queue/$id" < /dev/null > /dev/null 2>&1 &
echo "$id"
