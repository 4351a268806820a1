# Helpers of examples/dagger_tabletop.sh and examples/dagger_bag.sh (sourced; OUT must be set first).

log() { echo "[$(date +%H:%M:%S)] $*"; }

# stage NAME OUTPUT CMD...: run CMD unless NAME is done; a half-written OUTPUT of an interrupted run goes.
stage() {
    local name=$1 output=$2; shift 2
    [[ -f $OUT/done/$name ]] && return
    rm -rf "$output"
    log "$name"
    "$@" > "$OUT/logs/$name.log" 2>&1
    touch "$OUT/done/$name"
}

# ckpt NAME STEP: the checkpoint lerobot-train saved at STEP of run NAME.
ckpt() { echo "$OUT/runs/$1/checkpoints/$(printf %06d "$2")/pretrained_model"; }
