#!/usr/bin/env bash
# The tabletop recipe of docs/reproduce.md rows 63-69, end to end, with LeRobot's own commands:
# a grounded `cpu` backbone, 400 expert demonstrations, two DAgger rounds in which the expert takes
# over wherever the policy draws a new chunk, and a long final training; every policy is scored by
# `lerobot-eval` on new scenes (seed 1000, and the final one on 200 more from seed 5000).
#
# Usage: BACKBONE_SEED=3 OUT=runs/dagger_s3 bash examples/dagger_tabletop.sh
# Environment (defaults in brackets):
#   BACKBONE_SEED [1]      make-tiny-backbone --seed
#   OUT [runs/dagger_tabletop_s$BACKBONE_SEED]   everything goes under it; a rerun skips the stages
#                          marked done in $OUT/done and redoes an interrupted one
#   DEMOS [$OUT/data/demos]   an existing recording of `sim record --task tabletop --episodes 400
#                          --seed 100000 --vision-only` may be named here instead of recording it again
#   ROUND_STEPS [2000]     training steps of the base and round-1 policies
#   FINAL_STEPS [4000]     training steps on the demonstrations plus both rounds (rows 67 and 69: seed 1
#                          82% at 4000 and 84% at 6000, seed 2 80% at 4000)
#   COLLECT_ACTION_STEPS [4]  actions executed per chunk while collecting (rows 63-64 used 4;
#                          1 would start a takeover at every step, four times the data)
# About 2 hours on 2 CPU cores: the backbone 13-20 min, each 2000 steps 15-20 min, each round 6-10 min.
set -euo pipefail

BACKBONE_SEED=${BACKBONE_SEED:-1}
OUT=$(realpath -m "${OUT:-runs/dagger_tabletop_s$BACKBONE_SEED}")
DEMOS=$(realpath -m "${DEMOS:-$OUT/data/demos}")
ROUND_STEPS=${ROUND_STEPS:-2000}
FINAL_STEPS=${FINAL_STEPS:-4000}
COLLECT_ACTION_STEPS=${COLLECT_ACTION_STEPS:-4}
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
BACKBONE=$OUT/backbone
mkdir -p "$OUT/logs" "$OUT/data" "$OUT/done"

# log, stage (skip a stage marked done, redo an interrupted one) and ckpt.
source "$(dirname "${BASH_SOURCE[0]}")/dagger_stages.sh"

# train NAME DATA STEPS: row 39's recipe (VLM frozen, expert trained, cosine over the run's steps).
train() {
    local name=$1 data=$2 steps=$3
    stage "train_$name" "$OUT/runs/$name" lerobot-train --policy.path="$BACKBONE" \
        --policy.vlm_model_name="$BACKBONE/vlm" --policy.train_expert_only=true \
        --policy.freeze_vision_encoder=true --policy.push_to_hub=false --policy.device=cpu \
        --policy.optimizer_lr=1e-3 --policy.scheduler_warmup_steps=100 --policy.scheduler_decay_steps="$steps" \
        --dataset.repo_id=x/tabletop --dataset.root="$data" --batch_size=16 --steps="$steps" \
        --save_freq=2000 --num_workers=0 --output_dir="$OUT/runs/$name"
}

# evaluate NAME STEP EPISODES SEED: lerobot-eval on new scenes, a new chunk at every step.
evaluate() {
    local name=$1 step=$2 episodes=$3 seed=$4
    local id=eval_${name}_$(printf %06d "$step")_seed$seed
    stage "$id" "$OUT/eval/$id" lerobot-eval --policy.path="$(ckpt "$name" "$step")" --env.type=fuse_sim \
        --env.task=tabletop --env.ambiguous_prob=0 --policy.n_action_steps=1 --eval.n_episodes="$episodes" \
        --eval.batch_size=25 --eval.use_async_envs=false --policy.device=cpu --seed="$seed" \
        --output_dir="$OUT/eval/$id"
    log "success of $name @$step on $episodes new scenes (seed $seed): $(python -c \
        "import json,sys; print(json.load(open(sys.argv[1]))['overall']['pc_success'])" \
        "$OUT/eval/$id/eval_info.json")%"
}

# collect NAME POLICY SEED: the policy drives 200 new scenes, the expert takes over at each chunk it draws.
collect() {
    local name=$1 policy=$2 seed=$3
    stage "collect_$name" "$OUT/data/$name" lerobot-fuse sim record --task tabletop --episodes 200 \
        --seed "$seed" --vision-only --policy "$(ckpt "$policy" "$ROUND_STEPS")" --takeover-steps 8 \
        --n-action-steps "$COLLECT_ACTION_STEPS" --out "$OUT/data/$name"
}

# merge NAME SRC...: LeRobot's merge of recorded sets.
merge() {
    local name=$1; shift
    local ids=() roots=()
    for src in "$@"; do ids+=("x/$(basename "$src")"); roots+=("$src"); done
    stage "merge_$name" "$OUT/data/$name" lerobot-edit-dataset --new_repo_id="x/$name" \
        --new_root="$OUT/data/$name" --operation.type=merge \
        --operation.repo_ids="[$(IFS=,; echo "${ids[*]}")]" --operation.roots="[$(IFS=,; echo "${roots[*]}")]"
}

stage backbone "$BACKBONE" lerobot-fuse make-tiny-backbone "$BACKBONE" --size cpu --cameras primary wrist \
    --state-dim 7 --grounding-steps 1500 --seed "$BACKBONE_SEED"
if [[ $DEMOS == "$OUT/data/demos" ]]; then
    stage demos "$DEMOS" lerobot-fuse sim record --task tabletop --episodes 400 --seed 100000 --vision-only \
        --out "$DEMOS"
fi

train base "$DEMOS" "$ROUND_STEPS"
evaluate base "$ROUND_STEPS" 50 1000
collect round1 base 300000
merge demos_round1 "$DEMOS" "$OUT/data/round1"
train round1 "$OUT/data/demos_round1" "$ROUND_STEPS"
evaluate round1 "$ROUND_STEPS" 50 1000
collect round2 round1 310000
merge demos_round1_round2 "$DEMOS" "$OUT/data/round1" "$OUT/data/round2"
train final "$OUT/data/demos_round1_round2" "$FINAL_STEPS"
for step in $(seq 2000 2000 "$FINAL_STEPS"); do evaluate final "$step" 50 1000; done
evaluate final "$FINAL_STEPS" 200 5000
