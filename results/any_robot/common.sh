# Shared by the command scripts of results/any_robot/ (sourced, run from the repository root).
copy() {  # copy <run name> <results dir> <kind>: a paper run's metrics and its stages' metrics
  local run="runs/paper/$1" out="results/any_robot/$2"
  mkdir -p "$out"
  cp "$run/metrics.json" "$out/paper_$3.json"
  for st in learn perceive reach_joint reach_image; do
    cp "$run/$st/metrics.json" "$out/paper_$3_$st.json"
  done
}
robot_override() {  # robot_override <default|arm3dof|ur5|panda|...>: the config override of that robot
  case $1 in
    default) echo "" ;;
    arm3dof) echo "robot.urdf=tests/assets/arm3dof_skew.urdf" ;;
    *)       echo "robot=$1" ;;
  esac
}
perceive_scheme() {  # perceive_scheme <robot> <tag> <name>:<overrides, comma-separated> [perceive args ...]
  # a 2 s perceive run (4 arms, seed 0) -> results/any_robot/<robot>/perceive_scheme[_<tag>]_<name>.json
  # and its per-arm summary ..._belief.json (when the belief first leaves each arm by 0.05 rad)
  local robot=$1 tag=$2 name=${3%%:*} ov=${3#*:}
  shift 3
  local run="s21_${robot}_perceive${tag:+_$tag}_$name" out="results/any_robot/$robot/perceive_scheme${tag:+_$tag}_$name"
  python train/perceive.py $(robot_override "$robot") "$@" duration=2.0 $(echo "$ov" | tr , ' ') \
    progress=false figures=false name=$run
  cp "runs/perceive/$run/metrics.json" "$out.json"
  python results/any_robot/tools/belief_loss_summary.py "runs/perceive/$run" "${out}_belief.json"
}
#: the belief step at speed (session 21), as a perceive_scheme variant
IMPLICIT=implicit:agent.scheme=implicit,agent.predict_jerk=true
