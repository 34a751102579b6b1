#!/usr/bin/env bash
# The perceive stage with models learned in the run by the learners that know the kinematics
# (g_v=projective h=inertial; learn 5 s x 32 arms, then perceive 2 s x 4 arms, seed 0) on every
# robot, with the default belief step and with agent.scheme=implicit agent.predict_jerk=true, at
# af456aa (session 21). Writes results/any_robot/<robot>/perceive_scheme_learned_{default,implicit}.json
# and ..._belief.json. README table any_robot_perceive_scheme_learned. ~4-10 min per run on 2 cores.
# usage: bash results/any_robot/perceive_scheme_learned_commands.sh [robot ...]   (default: all four)
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/any_robot/common.sh
for robot in ${*:-default arm3dof ur5 panda}; do
  for v in default: $IMPLICIT; do perceive_scheme $robot learned $v g_v=projective h=inertial; done
done
