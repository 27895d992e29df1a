#!/bin/bash
# fine-tune A/B: defaults vs leg_contact=-2, from the GPU dec100 s0 weights, dense stones + beams, 64 CPU worlds
cd "${1:-.}"  # a folder holding ARM_sS/model_1500.pt (ft_make_start.py)
one() {  # arm seed extra-set
  local d=$1_s$2
  OMP_NUM_THREADS=1 afr-newton train --resume $d/model_1500.pt --iterations 1800 --device cpu --no-progress --set env.seed=$2 $3 > $d/train.log 2>&1
  OMP_NUM_THREADS=1 afr-newton evaluate $d/model_1800.pt --terrain dense_stones,beams --episodes 64 --device cpu --out $d/eval_1800 > $d/eval.log 2>&1
}
for s in 0 1; do
  one base $s "" & one leg $s "--set env.rewards.leg_contact=-2.0" & wait
done
echo done > all.done
