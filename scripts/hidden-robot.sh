# Sourced by the measurement scripts (scripts/measure-reality-gap,
# scripts/measure-model-assisted): their output folder, hidden parameter
# sets and an emulator hiding one. Needs $bin (the release binaries) and
# $out (the folder; prepare_out makes it).

# Makes the folder $out (and sets $out to its absolute path) for the
# measurement named $1 of settings $2, with a token and a square arena of
# $3 metres (4 if not given) at $5 px/m (200 if not given), the camera's
# image the arena and 20 px around it, the robot carried back to the
# middle when the marker ends within $4 metres of a wall (0.6 if not
# given). A folder that holds
# runs of other settings is refused: a run there is kept and the next run
# of the script does only what is missing.
prepare_out() {
    local name="$1" settings="$2" arena_m="${3:-4}" margin_m="${4:-0.6}" px_per_m="${5:-200}"
    if ! [[ "$arena_m" =~ ^[0-9]+$ ]] || [ "$arena_m" -lt 3 ] || [ "$arena_m" -gt 12 ]; then
        echo "the arena is $arena_m m; give whole metres, 3 to 12" >&2
        exit 2
    fi
    if ! python3 -c 'import sys; m, a = float(sys.argv[1]), float(sys.argv[2]); sys.exit(not 0 <= m < a / 2)' \
        "$margin_m" "$arena_m" 2>/dev/null; then
        echo "the edge margin is $margin_m m; give metres from 0 to under half the arena's $arena_m" >&2
        exit 2
    fi
    if ! [[ "$px_per_m" =~ ^[0-9]+$ ]] || [ "$px_per_m" -lt 50 ] || [ "$px_per_m" -gt 400 ]; then
        echo "the camera sees $px_per_m px/m; give whole pixels a metre, 50 to 400" >&2
        exit 2
    fi
    # A 4 m arena, a 0.6 m margin and 200 px/m say nothing of themselves,
    # so that earlier folders stay valid.
    [ "$arena_m" != 4 ] && settings="$settings, arena $arena_m m"
    [ "$margin_m" != 0.6 ] && settings="$settings, edge margin $margin_m m"
    [ "$px_per_m" != 200 ] && settings="$settings, $px_per_m px/m"
    mkdir -p "$out"
    out="$(cd "$out" && pwd)"
    if [ -e "$out/settings" ] && [ "$(cat "$out/settings")" != "$settings" ]; then
        echo "$out holds runs of other settings ($(cat "$out/settings")); not mixing them with $settings" >&2
        exit 2
    fi
    echo "$settings" > "$out/settings"
    (umask 077; echo "$name" > "$out/token")
    local far_px=$((20 + px_per_m * arena_m))
    cat > "$out/arena.toml" <<ARENA
cage_px = [20.0, 20.0, $far_px.0, $far_px.0]
cage_m = [$arena_m.0, $arena_m.0]
# Carried back to the middle when the marker ends within $margin_m m of a wall:
# a gait that walks 2 m a trial otherwise ends against one, and every
# trial after it is blocked there.
edge_margin_m = $margin_m
ARENA
}

# The hidden set of number $1: TOML on stdout.
hidden() {
    python3 - "$1" <<'EOF'
import random, sys
rng = random.Random(int(sys.argv[1]))
nominal = {
    ("contact", "ground_friction"): 0.8,
    ("actuator", "push_force_n"): 47.1,
    ("actuator", "pull_force_n"): 39.6,
    ("actuator", "max_speed_m_per_s"): 1.0,
    ("actuator", "pull_speed_m_per_s"): 1.0,
    ("actuator", "passive_friction_n"): 5.0,
    ("mass", "center_section_kg"): 5.988,
    ("mass", "edge_section_kg"): 1.158,
}
tables = {}
for (table, key), value in nominal.items():
    tables.setdefault(table, {})[key] = value * rng.uniform(0.7, 1.3)
tables["actuator"]["valve_delay_s"] = rng.uniform(0.0, 0.03)
for table, keys in tables.items():
    print(f"[{table}]")
    for key, value in keys.items():
        print(f"{key} = {value:.6f}")
EOF
}

# The nominal values the hidden set draws around must be the model's.
"$bin/evolve" settings | python3 -c '
import sys, tomllib
robot = tomllib.loads(sys.stdin.read())["robot"]
checks = {("contact","ground_friction"):0.8, ("actuator","push_force_n"):47.1,
          ("actuator","pull_force_n"):39.6, ("actuator","max_speed_m_per_s"):1.0,
          ("actuator","passive_friction_n"):5.0, ("mass","center_section_kg"):5.988,
          ("mass","edge_section_kg"):1.158}
for (t, k), v in checks.items():
    if abs(robot[t][k] - v) > 1e-9:
        sys.exit(f"the model'"'"'s {t}.{k} is {robot[t][k]}, not {v}: update this script")
'

# Starts an emulator at --speed max in the arena hiding "$1/hidden.toml",
# seeded $2, with more arguments after; sets emulator_pid and
# emulator_address.
start_emulator() {
    local dir="$1" seed="$2"
    shift 2
    # Made here, so that the wait below reads a file that is there before
    # the emulator's shell has opened it.
    : > "$dir/emulator.out"
    "$bin/capture" emulate --speed max --token-file "$out/token" --listen 127.0.0.1:0 \
        --camera-config "$out/arena.toml" --true-params "$dir/hidden.toml" --seed "$seed" \
        "$@" > "$dir/emulator.out" 2> "$dir/journal.txt" &
    emulator_pid=$!
    emulator_address=""
    for _ in $(seq 100); do
        emulator_address="$(sed -n 's/^listening on //p' "$dir/emulator.out")"
        [ -n "$emulator_address" ] && return 0
        sleep 0.1
    done
    echo "the emulator did not start: $(cat "$dir/journal.txt")" >&2
    return 1
}

# The masses of the hidden set in file $2 as arguments of flag $1
# (--measured, --model-measured), as a lab weighs a robot's sections: the
# array measured.
measured_masses() {
    local flag="$1" hidden="$2" key value
    measured=()
    while read -r key value; do
        measured+=("$flag" "mass.$key=$value")
    done < <(python3 -c '
import sys, tomllib
for key, value in tomllib.load(open(sys.argv[1], "rb"))["mass"].items():
    print(key, repr(value))' "$hidden")
}
