#!/bin/sh
# The "Protocols under the same network" study of docs/RESULTS.md: every number there comes from
# these sweeps. The default scenario, 20 s, reference mode; each sweep resumes where it stopped if
# this is run again. Every built-in protocol, with the NN on (adaptation gain 5000) and off (0)
# where it has one: ren-beard has none and ignores the gain.
# GRID=full (the default): 5 seeds everywhere, delay 0..50 steps, loss 0..0.9, bursts of 1..100
# steps, jitter over 0 and 25 steps of delay: 655 points, about an hour at JOBS=2 on 2 cores.
# GRID=reduced: the 99-point grid of an earlier session (1 seed under constant delay, 2 elsewhere).
# Tables and figures: python scripts/protocol_tables.py runs/protocols
set -e
COSIM="${COSIM:-python -m orchestrator.cli}"
JOBS="${JOBS:-1}"
GRID="${GRID:-full}"
OUT="${OUT:-runs/protocols}"
S="--mode reference --duration 20 --jobs $JOBS"
P="control.protocol+control.adaptation_gain=das-lewis+5000,das-lewis+0,das-lewis-age+5000,das-lewis-age+0,ren-beard+0"
if [ "$GRID" = full ]; then
  SEEDS=5; DELAY_SEEDS=5
  DELAYS=0,5,10,15,20,25,30,40,50
  # burst length 1, 5, 20 and 100 steps at a mean loss of 20 % (p_bad_good + p_good_bad)
  BURSTS=1+0.25,0.2+0.05,0.05+0.0125,0.01+0.0025
  LOSSES=0:0.9:0.1
  JITTER_DELAYS=0,25
elif [ "$GRID" = reduced ]; then
  SEEDS=2; DELAY_SEEDS=1
  DELAYS=0,5,10,25,50
  BURSTS=0.2+0.05,0.05+0.0125
  LOSSES=0.3,0.6,0.9
  JITTER_DELAYS=25
else
  echo "protocol_study.sh: GRID must be full or reduced, not '$GRID'" >&2
  exit 2
fi

# 1. constant delay on every link (with no loss the links draw nothing: the seed sets the NN's
#    input layer)
$COSIM sweep default --vary "$P" --vary links.default.delay=$DELAYS $S --seeds "$DELAY_SEEDS" \
  --out "$OUT/delay"
# 2. Gilbert-Elliott bursts at a mean loss of 20 % (lossless when good, lost when bad;
#    P(bad) = p_good_bad / (p_good_bad + p_bad_good) = 0.2, mean burst length 1 / p_bad_good)
$COSIM sweep default --vary "$P" --set links.default.model=gilbert_elliott \
  --vary links.default.p_bad_good+links.default.p_good_bad=$BURSTS $S --seeds "$SEEDS" \
  --out "$OUT/bursts"
# 3. Bernoulli loss on every link
$COSIM sweep default --vary "$P" --vary links.default.p=$LOSSES $S --seeds "$SEEDS" --out "$OUT/loss"
# 4. jitter: 0..10 steps of extra delay drawn per message, on top of a constant delay
$COSIM sweep default --vary "$P" --set links.default.jitter=10 --vary links.default.delay=$JITTER_DELAYS \
  $S --seeds "$SEEDS" --out "$OUT/jitter"
# 5. where das-lewis-age stops holding constant delay, between 25 and 50 steps (past the adaptation
#    threshold its NN never adapts, so NN on and off are one run)
$COSIM sweep default --set control.protocol=das-lewis-age --vary links.default.delay=30,35,40,45 $S \
  --seeds "$DELAY_SEEDS" --out "$OUT/age_limit"
# 6. the bursts target on 5 seeds: 20-step bursts at 20 % loss, das-lewis and das-lewis-age, NN on
$COSIM sweep default --vary control.protocol=das-lewis,das-lewis-age --set links.default.model=gilbert_elliott \
  --set links.default.p_bad_good=0.05 --set links.default.p_good_bad=0.0125 $S --seeds 5 \
  --out "$OUT/bursts_target"
