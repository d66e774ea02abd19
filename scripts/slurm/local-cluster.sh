#!/usr/bin/env bash
# A one-node SLURM on this machine, for the tests and for trying docs/scale.md's scripts:
# this machine is the controller and the only compute node (2 CPUs), everything (munge key,
# sockets, configuration, state, logs, PIDs) lives in STATE_DIR, nothing system-wide is
# configured or started.
#
#   bash scripts/slurm/local-cluster.sh install            Debian's slurm-wlm and munge (apt)
#   bash scripts/slurm/local-cluster.sh start STATE_DIR    write the configuration, start munged,
#                                                          slurmctld and slurmd, wait until the
#                                                          node is idle
#   bash scripts/slurm/local-cluster.sh stop STATE_DIR     stop the three daemons by their PIDs
#
# After `start`, point the clients at it:  export SLURM_CONF=STATE_DIR/slurm.conf
# The ports (default 16817 for slurmctld, 16818 for slurmd) can be changed with
# TRACEKIT_SLURM_PORT (slurmctld; slurmd takes the next one). Must run as root (slurmd starts
# jobs as their user).
set -euo pipefail

cmd="${1:-}"
state="${2:-}"

die() {
    echo "local-cluster: $*" >&2
    exit 1
}

install() {
    local missing=()
    for pkg in slurm-wlm munge; do
        dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
    done
    if [ "${#missing[@]}" -gt 0 ]; then
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}"
    fi
}

# Stop the daemon whose PID is in FILE (TERM, then KILL after 10 s).
stop_pid() {
    local file="$1" pid
    [ -f "$file" ] || return 0
    pid="$(cat "$file")"
    if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null; then
        kill -TERM "$pid" 2>/dev/null || true
        for _ in $(seq 100); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.1
        done
        kill -0 "$pid" 2>/dev/null && kill -KILL "$pid" 2>/dev/null || true
    fi
    rm -f "$file"
}

stop() {
    [ -n "$state" ] || die "usage: $0 stop STATE_DIR"
    stop_pid "$state/slurmd.pid"
    stop_pid "$state/slurmctld.pid"
    stop_pid "$state/munged.pid"
}

# Print the last lines of every log, for a failure message.
logs() {
    for f in "$state"/*.log; do
        [ -f "$f" ] || continue
        echo "---- $f" >&2
        tail -n 20 "$f" >&2
    done
}

start() {
    [ -n "$state" ] || die "usage: $0 start STATE_DIR"
    [ "$(id -u)" = 0 ] || die "must run as root (slurmd starts the jobs as their user)"
    for bin in munged mungekey slurmctld slurmd sinfo; do
        command -v "$bin" >/dev/null || die "$bin not found: run '$0 install' (Debian slurm-wlm and munge)"
    done
    mkdir -p "$state/spool" "$state/ctld" "$state/munge"
    state="$(cd "$state" && pwd)"
    chmod 700 "$state/munge"
    local host port
    host="$(hostname -s)"
    port="${TRACEKIT_SLURM_PORT:-16817}"

    # munge: its own key, socket, PID and log in STATE_DIR.
    [ -f "$state/munge/munge.key" ] || mungekey --create --keyfile="$state/munge/munge.key" >/dev/null
    chmod 600 "$state/munge/munge.key"
    munged --force \
        --key-file="$state/munge/munge.key" \
        --socket="$state/munge/munge.socket" \
        --pid-file="$state/munged.pid" \
        --log-file="$state/munged.log" \
        --seed-file="$state/munge/munged.seed" ||
        { logs; die "munged did not start"; }

    cat >"$state/slurm.conf" <<EOF
ClusterName=tracekit
SlurmctldHost=$host(127.0.0.1)
SlurmctldPort=$port
SlurmdPort=$((port + 1))
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$state/munge/munge.socket
StateSaveLocation=$state/ctld
SlurmdSpoolDir=$state/spool
SlurmctldPidFile=$state/slurmctld.pid
SlurmdPidFile=$state/slurmd.pid
SlurmctldLogFile=$state/slurmctld.log
SlurmdLogFile=$state/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SlurmdParameters=config_overrides
ReturnToService=2
SlurmdTimeout=60
InactiveLimit=0
KillWait=10
MinJobAge=600
NodeName=tknode NodeHostname=$host NodeAddr=127.0.0.1 CPUs=2 State=UNKNOWN
PartitionName=tk Nodes=tknode Default=YES MaxTime=INFINITE State=UP
EOF
    export SLURM_CONF="$state/slurm.conf"
    slurmctld -f "$SLURM_CONF" || { logs; stop; die "slurmctld did not start"; }
    slurmd -f "$SLURM_CONF" -N tknode || { logs; stop; die "slurmd did not start"; }

    # Ready when the node is idle (60 s at most).
    local status=""
    for _ in $(seq 120); do
        status="$(sinfo -h -N -o '%t' 2>/dev/null | head -n1 || true)"
        case "$status" in
        idle | idle~ | mix | alloc) break ;;
        esac
        sleep 0.5
    done
    case "$status" in
    idle | idle~ | mix | alloc) ;;
    *)
        logs
        stop
        die "the node did not become idle (state: '${status:-no answer from slurmctld}')"
        ;;
    esac
    echo "local-cluster: slurmctld and slurmd running on $host; export SLURM_CONF=$SLURM_CONF"
}

case "$cmd" in
install) install ;;
start) start ;;
stop) stop ;;
*) die "usage: $0 install | start STATE_DIR | stop STATE_DIR" ;;
esac
