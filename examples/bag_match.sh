#!/usr/bin/env bash
# FuSe against vision-only on the bag, end to end (docs/reproduce.md B67-B71): on one random `cpu`
# backbone, FuSe with the generative head's touch-command match as an action token
# (`--policy.match_token=true --policy.match_source=generative`) on 400 in-order demonstrations with touch
# and sound, and vision-only SmolVLA on the same demonstrations recorded `--vision-only`. Each is trained
# 2000 steps, then 2000 more from that checkpoint with the next seed (the schedule warmed up again), and
# scored by `lerobot-eval` replanning at every step on 200 new scenes (seeds 1000-4000, 50 each); FuSe also
# with touch and sound masked. Prints the table (Wilson intervals, Fisher's p) and writes
# $OUT/bag_match.png.
#
# Usage: OUT=runs/bag_match bash examples/bag_match.sh
# Environment (defaults in brackets):
#   OUT [runs/bag_match]   everything goes under it; a rerun skips the stages marked done in $OUT/done and
#                          redoes an interrupted one
#   BACKBONE [$OUT/backbone]  an existing make-tiny-backbone output may be named here
#   BACKBONE_SEED [1]      make-tiny-backbone --seed (random weights: --grounding-steps 0)
#   SEED [1000]            seed of the first training stage (the second uses SEED+1); B68/B69 used 1000,
#                          B70/B71 1002
#   STEPS [2000]           training steps of each of the two stages
#   EPISODES [400]         demonstrations recorded per data set
#   EVAL_EPISODES [50]     new scenes per scene seed (4 seeds)
# About 3 hours on 2 CPU cores: each FuSe stage 55-70 min, each vision-only stage about 20, each
# evaluation 2 min.
set -euo pipefail

OUT=$(realpath -m "${OUT:-runs/bag_match}")
BACKBONE_SEED=${BACKBONE_SEED:-1}
SEED=${SEED:-1000}
STEPS=${STEPS:-2000}
EPISODES=${EPISODES:-400}
EVAL_EPISODES=${EVAL_EPISODES:-50}
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
BACKBONE=$(realpath -m "${BACKBONE:-$OUT/backbone}")
HERE=$(dirname "${BASH_SOURCE[0]}")
mkdir -p "$OUT/logs" "$OUT/data" "$OUT/done"

# log, stage (skip a stage marked done, redo an interrupted one) and ckpt.
source "$HERE/dagger_stages.sh"

# FuSe's encoders and heads at the `tiny` model size (rows B1-B71), VLM frozen, chunks of 4; the match token.
source "$HERE/bag_fuse_flags.sh"
FUSE_FLAGS=("${BAG_FUSE_FLAGS[@]}" --policy.match_token=true --policy.match_source=generative)
# SmolVLA as rows 39 and B35 train it (VLM frozen, expert trained).
VISION_FLAGS=(
    --policy.vlm_model_name="$BACKBONE/vlm" --policy.train_expert_only=true
    --policy.freeze_vision_encoder=true --policy.optimizer_lr=1e-3 --policy.scheduler_warmup_steps=100
)
COMMON=(--policy.push_to_hub=false --policy.device=cpu --policy.scheduler_decay_steps="$STEPS" --batch_size=16
        --steps="$STEPS" --save_freq="$STEPS" --num_workers=0)

# train NAME DATA SEED START...: one stage of $STEPS steps from START (backbone flags or --policy.path=CKPT).
train() {
    local name=$1 data=$2 seed=$3; shift 3
    stage "train_$name" "$OUT/runs/$name" lerobot-train "$@" "${COMMON[@]}" \
        --dataset.repo_id="fuse_sim/$name" --dataset.root="$data" --seed="$seed" --output_dir="$OUT/runs/$name"
}

# evaluate NAME POLICY_NAME EVAL_FLAGS...: replanning at every step, EVAL_EPISODES new scenes per seed.
evaluate() {
    local name=$1 policy=$2; shift 2
    for scenes in 1000 2000 3000 4000; do
        stage "eval_${name}_seed$scenes" "$OUT/eval/${name}_seed$scenes" lerobot-eval \
            --policy.path="$(ckpt "$policy" "$STEPS")" --env.type=fuse_sim --env.task=bag "$@" \
            --policy.n_action_steps=1 --eval.n_episodes="$EVAL_EPISODES" --eval.batch_size=25 \
            --eval.use_async_envs=false --policy.device=cpu --seed="$scenes" \
            --output_dir="$OUT/eval/${name}_seed$scenes"
    done
}

if [[ ! -f $BACKBONE/config.json || $BACKBONE == "$OUT/backbone" ]]; then
    stage backbone "$BACKBONE" lerobot-fuse make-tiny-backbone "$BACKBONE" --size cpu --cameras primary \
        wrist --state-dim 7 --grounding-steps 0 --seed "$BACKBONE_SEED"
fi
for kind in fuse vision; do
    flags=()
    [[ $kind == vision ]] && flags=(--vision-only)
    stage "record_$kind" "$OUT/data/$kind" lerobot-fuse sim record --task bag --episodes "$EPISODES" \
        --seed 100000 --bag-search in_order "${flags[@]}" --out "$OUT/data/$kind"
done

train fuse_a "$OUT/data/fuse" "$SEED" --policy.type=fuse --policy.backbone_path="$BACKBONE" "${FUSE_FLAGS[@]}"
train fuse "$OUT/data/fuse" "$((SEED + 1))" --policy.path="$(ckpt fuse_a "$STEPS")"
evaluate fuse fuse
evaluate fuse_masked fuse --env.sensors=vision '--policy.optional_sensors=["tactile","audio"]'
train vision_a "$OUT/data/vision" "$SEED" --policy.path="$BACKBONE" "${VISION_FLAGS[@]}"
train vision "$OUT/data/vision" "$((SEED + 1))" --policy.path="$(ckpt vision_a "$STEPS")" \
    --policy.optimizer_lr=1e-3 --policy.scheduler_warmup_steps=100
evaluate vision vision --env.sensors=vision

python "$HERE/bag_match_summary.py" "$OUT" --policies fuse vision fuse_masked | tee "$OUT/summary.md"
