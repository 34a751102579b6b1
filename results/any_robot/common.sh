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
