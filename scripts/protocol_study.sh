#!/bin/sh
# The "Protocols under the same network" study of docs/RESULTS.md: every number there comes from
# these sweeps. The default scenario, 20 s, reference mode, one point at a time; each sweep resumes
# where it stopped if this is run again. Every built-in protocol, with the NN on (adaptation gain
# 5000) and off (0) where it has one: ren-beard has none and ignores the gain.
# This is the reduced grid RESULTS.md reports (the machine's CPU allowed no more on the day):
# 1 seed under constant delay (with no loss the links draw nothing: the seed only sets the NN's
# input layer), 2 seeds where the links draw. The full grid: SEEDS=5 DELAY_SEEDS=5 and the values in
# the comments. Tables and figures: python scripts/protocol_tables.py runs/protocols
set -e
COSIM="${COSIM:-python -m orchestrator.cli}"
JOBS="${JOBS:-1}"
SEEDS="${SEEDS:-2}"
DELAY_SEEDS="${DELAY_SEEDS:-1}"
S="--mode reference --duration 20 --jobs $JOBS"
OUT="${OUT:-runs/protocols}"
P="control.protocol+control.adaptation_gain=das-lewis+5000,das-lewis+0,das-lewis-age+5000,das-lewis-age+0,ren-beard+0"

# 1. constant delay on every link (full grid: 0,5,10,15,20,25,30,40,50)
$COSIM sweep default --vary "$P" --vary links.default.delay=0,5,10,25,50 $S --seeds "$DELAY_SEEDS" \
  --out "$OUT/delay"
# 2. Gilbert-Elliott bursts at a mean loss of 20 %, mean burst length 5 and 20 steps
#    (lossless when good, lost when bad; P(bad) = p_good_bad / (p_good_bad + p_bad_good) = 0.2)
#    (full grid: also 1 and 100 steps: 1+0.25, 0.01+0.0025)
$COSIM sweep default --vary "$P" --set links.default.model=gilbert_elliott \
  --vary links.default.p_bad_good+links.default.p_good_bad=0.2+0.05,0.05+0.0125 $S --seeds "$SEEDS" \
  --out "$OUT/bursts"
# 3. Bernoulli loss on every link (full grid: 0:0.9:0.1)
$COSIM sweep default --vary "$P" --vary links.default.p=0.3,0.9 $S --seeds "$SEEDS" --out "$OUT/loss"
# 4. jitter: 0..10 steps of extra delay drawn per message, on top of 25 steps (full grid: delay 0, 25)
$COSIM sweep default --vary "$P" --set links.default.jitter=10 --vary links.default.delay=25 $S \
  --seeds "$SEEDS" --out "$OUT/jitter"
# 5. where das-lewis-age stops holding constant delay, between 25 and 50 steps (past the adaptation
#    threshold its NN never adapts, so NN on and off are one run)
$COSIM sweep default --set control.protocol=das-lewis-age --vary links.default.delay=30,35,40,45 $S \
  --seeds "$DELAY_SEEDS" --out "$OUT/age_limit"
# 6. the bursts target on 5 seeds: 20-step bursts at 20 % loss, das-lewis and das-lewis-age, NN on
$COSIM sweep default --vary control.protocol=das-lewis,das-lewis-age --set links.default.model=gilbert_elliott \
  --set links.default.p_bad_good=0.05 --set links.default.p_good_bad=0.0125 $S --seeds 5 \
  --out "$OUT/bursts_target"
# 7. Bernoulli loss p = 0.6, between the two of sweep 3
$COSIM sweep default --vary "$P" --vary links.default.p=0.6 $S --seeds "$SEEDS" --out "$OUT/loss_mid"
