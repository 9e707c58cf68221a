#!/bin/sh
# The "Network effects" study of docs/RESULTS.md: every number there comes from these sweeps.
# The default scenario, 20 s, seeds 1..5, reference mode, one point at a time; each sweep
# resumes where it stopped if this is run again. Figures: cosim plot-sweep runs/study/NAME.
set -e
COSIM="${COSIM:-python -m orchestrator.cli}"
JOBS="${JOBS:-1}"
S="--seeds 5 --duration 20 --jobs $JOBS"
OUT=runs/study

# 1. Bernoulli loss on every link, 0 to 90 %
$COSIM sweep default --vary links.default.p=0:0.9:0.1 $S --out $OUT/loss
# 2. Gilbert-Elliott bursts, mean loss 20 %, mean burst length 1, 5, 20, 100 steps
#    (lossless when good, lost when bad; P(bad) = p_good_bad / (p_good_bad + p_bad_good) = 0.2)
$COSIM sweep default --set links.default.model=gilbert_elliott \
  --vary links.default.p_bad_good+links.default.p_good_bad=1+0.25,0.2+0.05,0.05+0.0125,0.01+0.0025 \
  $S --out $OUT/bursts
# 3. loss on the leader's link alone (0->3), and on one follower link alone (3->4)
$COSIM sweep default --vary 'links.0->3.p=0.3,0.6,0.9' $S --out $OUT/leader_link
$COSIM sweep default --vary 'links.3->4.p=0.3,0.6,0.9' $S --out $OUT/follower_link
# 4. delay on every link, 0 to 50 steps, without and with 5 steps of jitter
$COSIM sweep default --vary links.default.delay=0,5,10,20,50 --vary links.default.jitter=0,5 $S \
  --out $OUT/delay
# 5. NN on (adaptation gain 5000) and off (0) under loss
$COSIM sweep default --vary control.adaptation_gain=0,5000 --vary links.default.p=0,0.3,0.6,0.9 $S \
  --out $OUT/nn
#    and under delay (the tuning law then adapts on errors that are several steps old)
$COSIM sweep default --vary control.adaptation_gain=0,5000 --vary links.default.delay=0,5,10,20 $S \
  --out $OUT/nn_delay
# 6. where tracking breaks, against the coupling gain c and lambda
$COSIM sweep default --vary control.c=25,100,400 --vary links.default.p=0.6,0.8,0.9 $S --out $OUT/c
$COSIM sweep default --vary control.lambda=2.5,10,40 --vary links.default.p=0.6,0.8,0.9 $S --out $OUT/lambda
