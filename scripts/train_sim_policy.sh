#!/usr/bin/env bash
# Reproduce the shipped small CogACT (policy/weights/cogact_small_sim.pt) from scratch, seeded, on this CPU:
#
#   bash scripts/train_sim_policy.sh [WORK_DIR]          (default WORK_DIR: runs/sim_policy)
#
# 1. scripted-expert demonstrations on simulated time, both arms (franka_sim 240 attempts, seeds 0..239; realman_sim
#    180 attempts, seeds 0..179: its expert is slower and succeeds less often), the 12 training
#    instructions (every instruction the scenes understand except the two held-out block/plate pairs below),
#    128 px images, lighting / camera-pose / hand-eye randomized per seed; only successful episodes are kept;
#    franka_sim's with --whole-frame (the camera's whole centre square, as before its cameras[0].crop existed);
# 2. cogact-train of the small model end to end on both arms' episodes (one dataset, one set of q01/q99
#    statistics), bf16 autocast on AMX / AVX512-BF16, random-shift augmentation, the auxiliary chunk regression,
#    weights saved in bfloat16; two stages of STEPS steps (the second resumes from the first's saved model);
# 3. stage 3: franka_sim demonstrations as its profile frames them now (the workspace crop, 160 attempts, seeds
#    0..159) with realman_sim's (120 attempts, seeds 0..119), STEPS3 steps from stage 2's model, stage 2's statistics;
# 4. stage 4: more expert demonstrations of both arms (franka_sim 80 attempts, seeds 160..239, through the crop;
#    realman_sim 80 attempts, seeds 400..479), STEPS4 steps from stage 3's model on stage 3's and these episodes
#    together (lr 1.5e-4), stage 2's statistics;
# 5. stage 5: 300 more expert attempts per arm (franka_sim seeds 600..899 through the crop, realman_sim seeds
#    900..1199), STEPS5 steps from stage 4's model on stages 3, 4 and 5's episodes (955 episodes), lr 1.5e-4;
# 6. stage 6: the same episodes, STEPS6 steps from stage 5's model with the learning rate on a cosine decay to 0
#    (200 warm-up steps) and the saved model the exponential moving average of the weights (decay 0.999);
# 7. stage 7: 150 more expert attempts per arm on the weakest instructions only (red block on blue plate and the two
#    cup stackings; franka_sim seeds 1300..1449 through the crop, realman_sim seeds 1600..1749), STEPS7 steps from
#    stage 6's model on every episode of stages 3-7, lr 1e-4 on the cosine with the weights averaged again;
# 8. stage 8: 120 more expert attempts per arm of red block on blue plate (franka_sim seeds 1500..1619 through the
#    crop, realman_sim seeds 1800..1919), STEPS8 steps from stage 7's model on every episode of stages 3-8, lr 1e-4
#    on a third cosine with the weights averaged again;
# 9. the model copied to WORK_DIR/cogact_small_sim.pt (copy it over policy/weights/ to ship it).
#
# Held out of training entirely (the language-generalisation test of cogact-eval):
#   "put the green block on the yellow plate", "put the yellow block on the blue plate".
# Measured on the 2-core development VMs: demonstrations ~20 min, training 45 + 39 min (Intel, bf16 on AMX); stage 3
# demonstrations 9 + 5 min, training 33 min (AMD EPYC, fp32: no bf16 units); stage 4 demonstrations ~5 + 4 min,
# training 42 min (AMD EPYC, fp32); stage 5 demonstrations 6 + 6 min, training 14 min, stage 6 training 45 min,
# stage 7 demonstrations 7 + 5 min, training 43 min, stage 8 demonstrations 6 + 5 min, training 44 min (AMD EPYC,
# bf16 on AVX512-BF16) (see the closing notes of issue 11).
# The shipped model's demonstrations were all recorded before the task checker counted a block lying on a side face
# as on its plate (sim_mocks/tasks.py, after stage 8 was recorded): a run now also keeps the few expert episodes whose
# block came to rest that way, so its episode set can differ from the shipped one's by those.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${1:-runs/sim_policy}
BIN=.venv/bin
TRAIN="put the red block on the blue plate; put the red block on the yellow plate; put the green block on the blue plate; put the blue block on the blue plate; put the blue block on the yellow plate; put the yellow block on the yellow plate; stack the red cup into the green cup; stack the green cup into the red cup; put the red block in the basket; put the green block in the basket; put the blue block in the basket; put the yellow block in the basket"
declare -A EPISODES=([franka_sim]=240 [realman_sim]=180)
STEPS=${STEPS:-5000}  # per stage (1 and 2)
STEPS3=${STEPS3:-2000}
STEPS4=${STEPS4:-2000}
STEPS5=${STEPS5:-3000}
STEPS6=${STEPS6:-6000}
STEPS7=${STEPS7:-6000}
STEPS8=${STEPS8:-6000}

# demos ROBOT FOLDER EPISODES SEED [FLAG...]: cogact-demos into WORK/FOLDER/ROBOT, unless a finished run is there
demos() {
  local robot=$1 out="$WORK/$2/$1" episodes=$3 seed=$4
  shift 4
  if [ ! -f "$out/demos.json" ]; then
    rm -rf "$out"
    "$BIN/cogact-demos" --robot "$robot" --out "$out" --episodes "$episodes" --seed "$seed" \
      --instructions "$TRAIN" --image-size 128 --workers 2 "$@"
  fi
}

for robot in franka_sim realman_sim; do demos "$robot" demos "${EPISODES[$robot]}" 0 --whole-frame; done

# stage 1: a new model (instruction FiLM + spatial-softmax keypoints, policy/small_backbone.py) with the auxiliary
# chunk regression (policy/train.py), STEPS steps; stage 2: STEPS more from its saved model (a fresh AdamW, seed 1)
COMMON=(--episodes "$WORK/demos/franka_sim" "$WORK/demos/realman_sim" --dataset-name cogact_sim --batch-size 32
        --lr 2e-4 --repeats 4 --augment-shift 6 --precision auto --weights-dtype bfloat16 --aux-chunk-weight 1.0
        --save-every 1000 --max-cache-mb 2048 --steps "$STEPS")
"$BIN/cogact-train" "${COMMON[@]}" --output "$WORK/train_stage1" --small-model new --image-size 128 --seed 0
"$BIN/cogact-train" "${COMMON[@]}" --output "$WORK/train" --small-model "$WORK/train_stage1/model/small_policy.pt" \
  --seed 1

# stage 3: franka_sim through its workspace crop (runtime/robots/franka_sim.yaml, cameras[0].crop), with realman_sim
declare -A EPISODES3=([franka_sim]=160 [realman_sim]=120)
for robot in franka_sim realman_sim; do demos "$robot" demos_stage3 "${EPISODES3[$robot]}" 0; done
"$BIN/cogact-train" --episodes "$WORK/demos_stage3/franka_sim" "$WORK/demos_stage3/realman_sim" \
  --dataset-name cogact_sim --statistics "$WORK/train/dataset_statistics.json" --unnorm-key cogact_sim --batch-size 32 \
  --lr 2e-4 --repeats 4 --augment-shift 6 --precision auto --weights-dtype bfloat16 --aux-chunk-weight 1.0 \
  --save-every 500 --max-cache-mb 2048 --steps "$STEPS3" --output "$WORK/train_stage3" \
  --small-model "$WORK/train/model/small_policy.pt" --seed 5

# stage 4: more expert demonstrations of both arms, on seeds stage 3 did not use, trained on with stage 3's
declare -A SEED4=([franka_sim]=160 [realman_sim]=400)
for robot in franka_sim realman_sim; do demos "$robot" demos_stage4 80 "${SEED4[$robot]}"; done
"$BIN/cogact-train" --episodes "$WORK/demos_stage3/franka_sim" "$WORK/demos_stage3/realman_sim" \
  "$WORK/demos_stage4/franka_sim" "$WORK/demos_stage4/realman_sim" \
  --dataset-name cogact_sim --statistics "$WORK/train/dataset_statistics.json" --unnorm-key cogact_sim --batch-size 32 \
  --lr 1.5e-4 --repeats 4 --augment-shift 6 --precision auto --weights-dtype bfloat16 --aux-chunk-weight 1.0 \
  --save-every 500 --max-cache-mb 3072 --steps "$STEPS4" --output "$WORK/train_stage4" \
  --small-model "$WORK/train_stage3/model/small_policy.pt" --seed 7

# stage 5: 300 more expert attempts per arm on seeds no earlier stage used, trained on with stages 3 and 4's
declare -A SEED5=([franka_sim]=600 [realman_sim]=900)
for robot in franka_sim realman_sim; do demos "$robot" demos_stage5 300 "${SEED5[$robot]}"; done
DEMOS356=("$WORK/demos_stage3/franka_sim" "$WORK/demos_stage3/realman_sim" "$WORK/demos_stage4/franka_sim"
          "$WORK/demos_stage4/realman_sim" "$WORK/demos_stage5/franka_sim" "$WORK/demos_stage5/realman_sim")
TRAIN567=(--dataset-name cogact_sim --statistics "$WORK/train/dataset_statistics.json" --unnorm-key cogact_sim
          --batch-size 32 --repeats 4 --augment-shift 6 --precision auto --weights-dtype bfloat16 --aux-chunk-weight 1.0)
"$BIN/cogact-train" --episodes "${DEMOS356[@]}" "${TRAIN567[@]}" --lr 1.5e-4 --max-cache-mb 7168 --save-every 500 \
  --steps "$STEPS5" --output "$WORK/train_stage5" --small-model "$WORK/train_stage4/model/small_policy.pt" --seed 11

# stage 6: the same episodes, the learning rate decayed to 0 on a cosine, the weights' moving average saved
"$BIN/cogact-train" --episodes "${DEMOS356[@]}" "${TRAIN567[@]}" --lr 1.5e-4 --max-cache-mb 7168 --lr-schedule cosine \
  --warmup-steps 200 --ema 0.999 --save-every 1500 --steps "$STEPS6" --output "$WORK/train_stage6" \
  --small-model "$WORK/train_stage5/model/small_policy.pt" --seed 13

# stage 7: the weakest instructions of stage 6's evaluation (red block on blue plate, the cups) demonstrated again,
# and stage 6 trained on from, on a second cosine at a lower peak rate
WEAKEST="put the red block on the blue plate; stack the red cup into the green cup; stack the green cup into the red cup"
declare -A SEED7=([franka_sim]=1300 [realman_sim]=1600)
# (a later --instructions overrides the one demos() passes)
for robot in franka_sim realman_sim; do demos "$robot" demos_stage7 150 "${SEED7[$robot]}" --instructions "$WEAKEST"; done
"$BIN/cogact-train" --episodes "${DEMOS356[@]}" "$WORK/demos_stage7/franka_sim" "$WORK/demos_stage7/realman_sim" \
  "${TRAIN567[@]}" --lr 1e-4 --max-cache-mb 8192 --lr-schedule cosine --warmup-steps 200 --ema 0.999 --save-every 1500 \
  --steps "$STEPS7" --output "$WORK/train_stage7" --small-model "$WORK/train_stage6/model/small_policy.pt" --seed 17

# stage 8: the headline instruction (red block on blue plate) demonstrated again, stage 7 trained on from, a third
# cosine
declare -A SEED8=([franka_sim]=1500 [realman_sim]=1800)
for robot in franka_sim realman_sim; do
  demos "$robot" demos_stage8 120 "${SEED8[$robot]}" --instructions "put the red block on the blue plate"
done
"$BIN/cogact-train" --episodes "${DEMOS356[@]}" "$WORK/demos_stage7/franka_sim" "$WORK/demos_stage7/realman_sim" \
  "$WORK/demos_stage8/franka_sim" "$WORK/demos_stage8/realman_sim" \
  "${TRAIN567[@]}" --lr 1e-4 --max-cache-mb 8192 --lr-schedule cosine --warmup-steps 200 --ema 0.999 --save-every 1500 \
  --steps "$STEPS8" --output "$WORK/train_stage8" --small-model "$WORK/train_stage7/model/small_policy.pt" --seed 19

cp "$WORK/train_stage8/model/small_policy.pt" "$WORK/cogact_small_sim.pt"
echo "model: $WORK/cogact_small_sim.pt ($(du -h "$WORK/cogact_small_sim.pt" | cut -f1)); loss curves: $WORK/train/loss_curve.png (stages 1-2), $WORK/train_stage{3,4,5,6,7,8}/loss_curve.png"
