#!/usr/bin/env bash
# The bag with the tabletop recipe's lessons (docs/reproduce.md rows 60-71): FuSe (both auxiliary losses)
# on 400 in-order demonstrations with touch and sound, or its vision-only baseline (SmolVLA, row 39's
# recipe), scored by `lerobot-eval` on new scenes executing 4-action chunks (as rows B1-B27) and
# replanning at every step; then a DAgger round in which `bag_expert_action` takes over wherever the policy
# draws a new chunk, and a training on both.
#
# Usage: OUT=runs/dagger_bag bash examples/dagger_bag.sh
#        POLICY=vision BACKBONE=runs/dagger_bag/backbone OUT=runs/dagger_bag_vision \
#            bash examples/dagger_bag.sh
# Environment (defaults in brackets):
#   POLICY [fuse]          fuse: FuSe with touch and sound; vision: SmolVLA on `--vision-only` recordings
#   BACKBONE [$OUT/backbone]  an existing make-tiny-backbone output may be named here (the two policies
#                          of one comparison share it)
#   BACKBONE_SEED [1]      make-tiny-backbone --seed
#   GROUNDING_STEPS [1500] make-tiny-backbone --grounding-steps (rows B14-B15: a random backbone, 0, did as
#                          well on the bag as a grounded one)
#   OUT [runs/dagger_bag_s$BACKBONE_SEED]   everything goes under it; a rerun skips the stages marked
#                          done in $OUT/done and redoes an interrupted one
#   BASE_STEPS [2000]      training steps of the policy on the demonstrations (rows B3, B7)
#   ROUND_INIT [backbone]  what the round-1 training starts from: `backbone` (the tabletop recipe) or
#                          `base` (LeRobot's finetuning of the base checkpoint, --policy.path; cheaper)
#   ROUND_STEPS [2000]     training steps of the round-1 policy
#   MATCH [none]           generative: FuSe with `--policy.match_token=true --policy.match_source=generative`
#                          (the generative head's score of touch against the instruction's tactile command
#                          as a token of the action pass; docs/reproduce.md B34, B39-B43, B47-B48); fuse only
# A FuSe step costs 1.3-1.8 s here, so each 2000 steps take about 50 minutes on 2 CPU cores.
set -euo pipefail

BACKBONE_SEED=${BACKBONE_SEED:-1}
GROUNDING_STEPS=${GROUNDING_STEPS:-1500}
OUT=$(realpath -m "${OUT:-runs/dagger_bag_s$BACKBONE_SEED}")
BASE_STEPS=${BASE_STEPS:-2000}
ROUND_INIT=${ROUND_INIT:-backbone}
ROUND_STEPS=${ROUND_STEPS:-2000}
POLICY=${POLICY:-fuse}
MATCH=${MATCH:-none}
export HF_HUB_OFFLINE=1 OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
BACKBONE=$(realpath -m "${BACKBONE:-$OUT/backbone}")
DEMOS=$OUT/data/demos
case $POLICY in
    fuse) RECORD_FLAGS=() EVAL_FLAGS=() ;;
    vision) RECORD_FLAGS=(--vision-only) EVAL_FLAGS=(--env.sensors=vision) ;;
    *) echo "POLICY: expected fuse or vision, found '$POLICY'" >&2; exit 2 ;;
esac
case $MATCH in
    none) MATCH_FLAGS=() ;;
    generative) MATCH_FLAGS=(--policy.match_token=true --policy.match_source=generative) ;;
    *) echo "MATCH: expected none or generative, found '$MATCH'" >&2; exit 2 ;;
esac
if [[ $MATCH != none && $POLICY != fuse ]]; then
    echo "MATCH=$MATCH needs POLICY=fuse (the match token is FuSe's), found POLICY=$POLICY" >&2; exit 2
fi
mkdir -p "$OUT/logs" "$OUT/data" "$OUT/done"

# log, stage (skip a stage marked done, redo an interrupted one) and ckpt.
source "$(dirname "${BASH_SOURCE[0]}")/dagger_stages.sh"

# The `tiny` model size of the FuSe encoders and heads (rows B1-B27), VLM frozen, chunks of 4.
source "$(dirname "${BASH_SOURCE[0]}")/bag_fuse_flags.sh"
FUSE_FLAGS=("${BAG_FUSE_FLAGS[@]}" --policy.push_to_hub=false --policy.device=cpu)

# SmolVLA as rows 39 and 60-71 train it (VLM frozen, expert trained).
VISION_FLAGS=(
    --policy.vlm_model_name="$BACKBONE/vlm" --policy.train_expert_only=true
    --policy.freeze_vision_encoder=true --policy.optimizer_lr=1e-3 --policy.scheduler_warmup_steps=100
    --policy.push_to_hub=false --policy.device=cpu
)

# train NAME DATA STEPS INIT: the policy from the backbone, or (INIT a checkpoint) from that checkpoint.
train() {
    local name=$1 data=$2 steps=$3 init=${4:-}
    local start flags
    if [[ $POLICY == fuse ]]; then
        start=(--policy.type=fuse --policy.backbone_path="$BACKBONE")
        flags=("${FUSE_FLAGS[@]}" "${MATCH_FLAGS[@]}")
    else
        start=(--policy.path="$BACKBONE") flags=("${VISION_FLAGS[@]}")
    fi
    [[ -n $init ]] && start=(--policy.path="$init")
    stage "train_$name" "$OUT/runs/$name" lerobot-train "${start[@]}" "${flags[@]}" \
        --policy.scheduler_decay_steps="$steps" --dataset.repo_id="fuse_sim/$name" --dataset.root="$data" \
        --batch_size=16 --steps="$steps" --save_freq="$steps" --num_workers=0 --seed=1000 \
        --output_dir="$OUT/runs/$name"
}

# evaluate NAME STEP ACTION_STEPS: lerobot-eval on 50 new scenes (seed 1000), a new chunk every ACTION_STEPS.
evaluate() {
    local name=$1 step=$2 action_steps=$3
    local id=eval_${name}_$(printf %06d "$step")_act$action_steps
    stage "$id" "$OUT/eval/$id" lerobot-eval --policy.path="$(ckpt "$name" "$step")" --env.type=fuse_sim \
        --env.task=bag "${EVAL_FLAGS[@]}" --policy.n_action_steps="$action_steps" --eval.n_episodes=50 \
        --eval.batch_size=25 \
        --eval.use_async_envs=false --policy.device=cpu --seed=1000 --output_dir="$OUT/eval/$id"
    log "success of $name @$step, $action_steps actions per chunk, on 50 new scenes: $(python -c \
        "import json,sys; print(json.load(open(sys.argv[1]))['overall']['pc_success'])" \
        "$OUT/eval/$id/eval_info.json")%"
}

if [[ ! -f $BACKBONE/config.json || $BACKBONE == "$OUT/backbone" ]]; then
    stage backbone "$BACKBONE" lerobot-fuse make-tiny-backbone "$BACKBONE" --size cpu --cameras primary \
        wrist --state-dim 7 --grounding-steps "$GROUNDING_STEPS" --seed "$BACKBONE_SEED"
fi
stage demos "$DEMOS" lerobot-fuse sim record --task bag --episodes 400 --seed 100000 --bag-search in_order \
    "${RECORD_FLAGS[@]}" --out "$DEMOS"

train demos "$DEMOS" "$BASE_STEPS"
evaluate demos "$BASE_STEPS" 4
evaluate demos "$BASE_STEPS" 1
# DAgger round 1: the base policy drives 200 new scenes (4 actions per chunk), the in-order expert takes
# over for 8 steps wherever it draws a chunk; touch and sound are recorded with every takeover.
stage collect_round1 "$OUT/data/round1" lerobot-fuse sim record --task bag --episodes 200 --seed 300000 \
    --bag-search in_order --policy "$(ckpt demos "$BASE_STEPS")" --takeover-steps 8 --n-action-steps 4 \
    "${RECORD_FLAGS[@]}" --out "$OUT/data/round1"
stage merge_round1 "$OUT/data/demos_round1" lerobot-fuse edit-dataset merge \
    --roots "$DEMOS" "$OUT/data/round1" --repo-ids fuse_sim/demos fuse_sim/round1 \
    --out "$OUT/data/demos_round1" --new-repo-id fuse_sim/demos_round1
init=""
[[ $ROUND_INIT == base ]] && init=$(ckpt demos "$BASE_STEPS")
train demos_round1 "$OUT/data/demos_round1" "$ROUND_STEPS" "$init"
evaluate demos_round1 "$ROUND_STEPS" 1
evaluate demos_round1 "$ROUND_STEPS" 4
