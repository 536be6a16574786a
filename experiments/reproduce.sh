#!/usr/bin/env bash
# Reproduce the chapter-6 experiments of docs/results.md: sweeps, evaluations, tables and figures.
#
#   bash experiments/reproduce.sh 6.2          # one experiment
#   bash experiments/reproduce.sh all          # 6.1 to 6.5 in order
#   bash experiments/reproduce.sh 6.1b         # issue 12: hops and aggregation on rendezvous, 5 seeds
#   bash experiments/reproduce.sh 6.1c         # issue 12: hops 1, 2, 4 at 60 iterations, 5 seeds
#   bash experiments/reproduce.sh 6.2b         # issue 12: downward ablation (train 20, evaluate 5), 5 seeds
#   bash experiments/reproduce.sh 6.3b         # issue 12: aggregation on dispersion, 5 seeds
#   bash experiments/reproduce.sh 6.4b         # issue 12: culling x hops at 1.54 M agent-steps, random starts, 5 seeds
#   RUNS=/data/sweeps WORKERS=4 bash experiments/reproduce.sh 6.4
#
# RUNS (default experiments/runs) holds the sweep directories, WORKERS (default 2) the runs trained at
# once. Rerunning resumes: finished runs are skipped, partial ones continue from their checkpoints.
# Tables are printed (markdown, as pasted into docs/results.md); figures go to docs/figures/.
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-experiments/runs}
WORKERS=${WORKERS:-2}
FIG=docs/figures

sweep() { python -m ppo sweep "experiments/$1.toml" --out "$RUNS/$1" --workers "$WORKERS" --no-progress; }
table() { python experiments/table.py "$@"; }

run_6_1() {
  local S=$RUNS/6.1-rendezvous-hops-latent
  sweep 6.1-rendezvous-hops-latent
  python -m ppo summarize "$S"
  table "$S" --group-by policy.num_hops policy.latent_size
  table "$S" --group-by policy.num_hops
  table "$S" --group-by policy.latent_size
  python -m ppo plot "$S" --y eval_final_mean_pairwise_distance --group-by hops --group-by latent --out $FIG/results_6_1_hops_latent.png
  python -m ppo plot "$S" --y eval_final_mean_pairwise_distance --group-by hops --filter latent=8 --out $FIG/results_6_1_latent8.png
}

run_6_2() {
  local S=$RUNS/6.2-rendezvous-ablation-agents
  local d=final_mean_pairwise_distance
  sweep 6.2-rendezvous-ablation-agents
  python -m ppo summarize "$S"
  table "$S" --group-by env.num_agents policy.num_hops --metric eval_n20_$d --columns eval_n5_$d eval_n10_$d
  table "$S" --group-by env.num_agents policy.num_hops --metric eval_n5_$d --columns eval_n20_$d
  python -m ppo plot "$S" --y eval_n20_$d --group-by hops --panel-by agents --out $FIG/results_6_2_eval20.png
  python -m ppo plot "$S" --y eval_n5_$d --group-by hops --panel-by agents --out $FIG/results_6_2_eval5.png
}

run_6_3() {
  local S=$RUNS/6.3-dispersion-reward-hops
  sweep 6.3-dispersion-reward-hops
  python -m ppo summarize "$S"
  python experiments/dispersion_baselines.py
  table "$S" --group-by env.options.dispersion_fn policy.num_hops --metric eval_mean_return \
    --columns eval_final_dispersion_score eval_final_nearest_neighbor_distance eval_final_mean_pairwise_distance --no-solved
  table "$S" --group-by env.options.dispersion_fn --metric eval_mean_return \
    --columns eval_final_dispersion_score eval_final_nearest_neighbor_distance eval_final_mean_pairwise_distance --no-solved
  python -m ppo plot "$S" --y eval_mean_return --group-by hops --panel-by reward --out $FIG/results_6_3_return_hops.png
  python -m ppo plot "$S" --y eval_final_nearest_neighbor_distance --group-by reward --out $FIG/results_6_3_nearest_neighbor.png
  python -m ppo plot "$S" --episodes reward=x_hops=2_seed=0 reward=min_hops=2_seed=0 reward=max_hops=2_seed=0 --out $FIG/results_6_3_episodes.png
}

run_6_4() {
  local S=$RUNS/6.4-rendezvous-culling-hops
  sweep 6.4-rendezvous-culling-hops
  python -m ppo summarize "$S"
  table "$S" --group-by observation policy.num_hops
  table "$S" --group-by observation
  table "$S" --group-by policy.num_hops --where observation=radius25
  python -m ppo plot "$S" --y eval_final_mean_pairwise_distance --group-by observation --filter observation=none \
    --filter observation=knn50 --filter observation=knn25 --filter observation=knn12.5 --out $FIG/results_6_4_knn.png
  python -m ppo plot "$S" --y eval_final_mean_pairwise_distance --group-by observation --filter observation=none \
    --filter observation=radius50 --filter observation=radius25 --filter observation=radius12.5 --out $FIG/results_6_4_radius.png
  python -m ppo plot "$S" --y eval_final_mean_pairwise_distance --group-by hops --panel-by observation \
    --filter observation=radius25 --filter observation=radius12.5 --out $FIG/results_6_4_radius_hops.png
  python -m ppo plot "$S" --y eval_final_mean_pairwise_distance --group-by hops --panel-by observation \
    --filter observation=knn50 --filter observation=knn25 --filter observation=knn12.5 --out $FIG/results_6_4_knn_hops.png
  python -m ppo plot "$S" --episodes observation=knn25_hops=2_seed=0 observation=radius25_hops=2_seed=0 --out $FIG/results_6_4_episodes.png
}

run_6_5() {
  local S=$RUNS/6.5-pursuit-single-evader
  sweep 6.5-pursuit-single-evader
  python -m ppo evaluate-sweep "$S" --agents 10 --episodes 64
  table "$S" --group-by policy.num_hops policy.type_combine --metric eval_capture_rate --solved-above 1.0 \
    --columns eval_mean_capture_time eval_n10_random_capture_rate
  python -m ppo plot "$S" --y eval_capture_rate --group-by hops --group-by combine --out $FIG/results_6_5_capture_rate.png
  python -m ppo plot "$S" --y episode_caught --group-by hops --group-by combine --out $FIG/results_6_5_training_catches.png
  local first; first=$(ls -d "$S"/hops=2_combine=concat_seed=0-* | head -n 1)
  python bench/eval_pursuit_baselines.py "$first" --episodes 32 --json "$S/baselines.json"
}

# issue 12, chapter-6 gaps: random starts, 5 seeds, IQM [95 % bootstrap] over seeds; per-seed CSVs in docs/
run_6_1b() {
  local S=$RUNS/6.1b-rendezvous-hops-aggregation
  local d=eval_random_final_mean_pairwise_distance
  sweep 6.1b-rendezvous-hops-aggregation
  python -m ppo summarize "$S"
  table "$S" --group-by setting --metric $d --solved-below 0.1 \
    --columns eval_random_solved_rate eval_final_mean_pairwise_distance --seeds-csv docs/results_6_1b_rendezvous_seeds.csv
  python -m ppo plot "$S" --y $d --group-by setting --filter setting=mean-h1 --filter setting=mean-h2 \
    --filter setting=mean-h3 --filter setting=mean-h4 --out $FIG/results_6_1b_hops.png
  python -m ppo plot "$S" --y $d --group-by setting --filter setting=mean-h2 --filter setting=sum-h2 \
    --filter setting=max-h2 --filter setting=attention-h2 --out $FIG/results_6_3b_rendezvous_aggregation.png
}

run_6_1c() {
  local S=$RUNS/6.1c-rendezvous-hops-60it
  sweep 6.1c-rendezvous-hops-60it
  python -m ppo summarize "$S"
  table "$S" --group-by setting --metric eval_random_final_mean_pairwise_distance --solved-below 0.1 \
    --columns eval_random_solved_rate eval_final_mean_pairwise_distance --seeds-csv docs/results_6_1c_rendezvous_hops_60it_seeds.csv
  python -m ppo plot "$S" --y eval_random_solved_rate --group-by setting --out $FIG/results_6_1c_hops_60it.png
}

run_6_2b() {
  local S=$RUNS/6.2b-rendezvous-downward-5-seeds
  sweep 6.2b-rendezvous-downward-5-seeds
  python -m ppo summarize "$S"
  table "$S" --group-by policy.num_hops --metric eval_n5_random_solved_rate --solved-above 0.5 \
    --columns eval_n5_random_final_mean_pairwise_distance eval_n20_random_solved_rate \
    eval_n20_random_final_mean_pairwise_distance eval_n10_random_solved_rate eval_n5_final_mean_pairwise_distance \
    --seeds-csv docs/results_6_2b_downward_seeds.csv
  python -m ppo plot "$S" --y eval_n5_random_solved_rate --group-by hops --out $FIG/results_6_2b_downward_solved_n5.png
  python -m ppo plot "$S" --y eval_n20_random_solved_rate --group-by hops --out $FIG/results_6_2b_downward_solved_n20.png
}

run_6_3b() {
  local S=$RUNS/6.3b-dispersion-aggregation
  sweep 6.3b-dispersion-aggregation
  python -m ppo summarize "$S"
  python experiments/dispersion_baselines.py --start random --episodes 64 --functions x
  table "$S" --group-by policy.reducer --metric eval_random_mean_return --no-solved \
    --columns eval_random_final_dispersion_score eval_random_final_nearest_neighbor_distance eval_mean_return \
    eval_final_nearest_neighbor_distance --seeds-csv docs/results_6_3b_dispersion_aggregation_seeds.csv
  python -m ppo plot "$S" --y eval_random_mean_return --group-by agg --out $FIG/results_6_3b_dispersion_aggregation.png
}

run_6_4b() {
  local S=$RUNS/6.4b-rendezvous-culling-random-starts
  sweep 6.4b-rendezvous-culling-random-starts
  python -m ppo summarize "$S"
  python experiments/culling_baselines.py
  table "$S" --group-by setting --metric eval_random_final_mean_pairwise_distance --solved-below 0.1 \
    --columns eval_random_solved_rate eval_random_solved_low eval_random_solved_high eval_final_mean_pairwise_distance \
    --seeds-csv docs/results_6_4b_culling_seeds.csv
  python -m ppo plot "$S" --y eval_random_solved_rate --group-by setting --out $FIG/results_6_4b_solved.png
  python -m ppo plot "$S" --y eval_random_final_mean_pairwise_distance --group-by setting --out $FIG/results_6_4b_distance.png
}

case "${1:-}" in
  6.1) run_6_1 ;; 6.2) run_6_2 ;; 6.3) run_6_3 ;; 6.4) run_6_4 ;; 6.5) run_6_5 ;;
  6.1b) run_6_1b ;; 6.1c) run_6_1c ;; 6.2b) run_6_2b ;; 6.3b) run_6_3b ;; 6.4b) run_6_4b ;;
  all) run_6_1; run_6_2; run_6_3; run_6_4; run_6_5 ;;
  *) echo "usage: bash experiments/reproduce.sh 6.1|6.2|6.3|6.4|6.5|6.1b|6.1c|6.2b|6.3b|6.4b|all" >&2; exit 2 ;;
esac
