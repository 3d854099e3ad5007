#!/bin/bash
# Long crowd-mix teacher run (issue 14), from a git worktree of commit eaa8198 so that edits in /work/main do not reach it.
# Restarted at 14:08 from its 10.4-minute checkpoint with --critic-updates 5000 (was 8000) and --actor-starts-updates 1000 (was 4000): the shared machine ran it at a quarter of a core.
cd /tmp/teacher_mix_src
exec nice -n 5 env OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 python scripts/train_teacher.py \
  --mix circle:1:2,circle:5:4,circle:10:4,circle:15:4,circle:20:6,square:5:3,square:10:3,square:20:4,square:30:6 \
  --init-actor policies/checkpoints/teacher_qsm --bc-updates 0 --demo-episodes 1000 --critic-updates 5000 \
  --actor-starts-updates 1000 --buffer-size 500000 \
  --eval-cells circle:5,circle:10,circle:20,square:20,square:30 --eval-episodes 100 --eval-every-minutes 8 \
  --checkpoint-every-minutes 10 --max-minutes 95 \
  --final-eval-cells circle:5,circle:10,circle:15,circle:20,square:5,square:10,square:20,square:30 --final-eval-episodes 500 \
  --out-dir /work/main/runs/teacher_mix --ship /work/main/runs/teacher_mix/shipped
