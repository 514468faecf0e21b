# Sourced by .ci/run and scripts/test: `stage NAME COMMAND...` runs COMMAND,
# says how long it took, and adds the line to the list that `stages_report`
# prints, so that a slow run says where its time went. The list is a file
# (NONAPED_STAGES) shared with the scripts a stage runs, whose own stages
# are listed indented under it.

# The outermost script keeps the list and prints it when it exits.
if [ -z "${NONAPED_STAGES:-}" ]; then
    NONAPED_STAGES="$(mktemp)"
    export NONAPED_STAGES
    export NONAPED_STAGE_DEPTH=0 NONAPED_STAGE_PATH=""
    trap 'stop_background; stages_report; rm -f "$NONAPED_STAGES"' EXIT
fi

stage() {
    local name="$1" status=0 start path took line
    start="$(date +%s)"
    # Where the stage is in the tree of stages: its parent's path and its
    # own start (in nanoseconds, so that siblings sort in start order).
    # A background stage's start is when it was started, not when its
    # subshell got to run.
    path="$NONAPED_STAGE_PATH/${stage_started:-$(date +%s%N)}"
    unset stage_started
    shift
    echo "=== $name" >&2
    NONAPED_STAGE_DEPTH=$((NONAPED_STAGE_DEPTH + 1)) NONAPED_STAGE_PATH="$path" \
        "$@" || status=$?
    took=$(($(date +%s) - start))
    line="$(printf '%*s%s' $((NONAPED_STAGE_DEPTH * 2)) '' "$name")"
    line="$(printf '%-52s %2d min %02d s' "$line" $((took / 60)) $((took % 60)))"
    [ "$status" -eq 0 ] || line="$line  FAILED (exit $status)"
    echo "=== $line" >&2
    # Nested stages finish first; the file is read in tree order below.
    printf '%s\t%s\n' "$path" "$line" >>"$NONAPED_STAGES"
    return "$status"
}

# `background_stage NAME COMMAND...` starts a stage in the background, its
# output kept aside until `await_stage NAME` waits for it, prints that
# output in one piece and returns its status.
declare -gA stage_pids stage_logs
background_stage() {
    local name="$1"
    shift
    stage_logs[$name]="$(mktemp)"
    echo "=== $name: started in the background" >&2
    stage_started="$(date +%s%N)" stage "$name" "$@" >"${stage_logs[$name]}" 2>&1 &
    stage_pids[$name]=$!
}
await_stage() {
    local name="$1" status=0
    wait "${stage_pids[$name]}" || status=$?
    cat "${stage_logs[$name]}" >&2
    rm -f "${stage_logs[$name]}"
    return "$status"
}

# A script that stops early stops what it started in the background too,
# with everything those started.
kill_tree() {
    local child
    for child in $(ps -o pid= --ppid "$1" 2>/dev/null); do
        kill_tree "$child"
    done
    kill "$1" 2>/dev/null || true
}
stop_background() {
    local name
    for name in "${!stage_pids[@]}"; do
        if kill -0 "${stage_pids[$name]}" 2>/dev/null; then
            echo "=== $name: stopped" >&2
            kill_tree "${stage_pids[$name]}"
        fi
        rm -f "${stage_logs[$name]}"
    done
}

# Every stage so far, in the order they started, each stage's own stages
# indented under it.
stages_report() {
    echo "--- time by stage" >&2
    LC_ALL=C sort -t "$(printf '\t')" -k1,1 "$NONAPED_STAGES" | cut -f2 >&2
}
