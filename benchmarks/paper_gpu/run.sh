#!/usr/bin/env bash
# The paper-resolution runs on the GPU machine (docs/RESULTS_GPU.md), after benchmarks/paper_gpu/stage.sh's parts were
# copied into /tmp/g18/parts by earlier `run` calls on the same warm machine:
#
#     LIMIT=570 PAR=4 bash benchmarks/paper_gpu/run.sh benchmarks/paper_gpu/jobs_hand_eval_4.txt
#
# A job file has one line per run: SUBJECT NAME SHOTS [Hydra overrides of havefun.reconstruct...], SUBJECT being
# KIND_SPLIT_INDEX (hand_eval_000). It unpacks the parts once, generates the subjects it needs on the CPU cores (the
# workflow/config.paper.yaml settings: 512², supersample 2, 24 eval views, texture 1024, noise level 1), runs
# reconstruct (preset=paper, device=cuda) + evaluate, PAR jobs at a time, each under what is left of LIMIT seconds, and
# writes the metrics, meta, logs and eval grids to $OUT/g18. A finished job is skipped next time; a killed one
# resumes from its checkpoint (resume=auto). PRESET, DEV, RES, PY, W (the work folder, /tmp/g18) and CACHE (an existing
# $HAVEFUN_CACHE_DIR instead of the bundle's) can be set: tests/test_benchmarks_paper_gpu.py runs it on the CPU with
# PRESET=test DEV=cpu RES=32.
set -u
T0=$(date +%s); LIMIT=${LIMIT:-570}; PAR=${PAR:-4}; JOBS=${1:-benchmarks/paper_gpu/jobs_hand_eval_4.txt}
PRESET=${PRESET:-paper}; DEV=${DEV:-cuda}; RES=${RES:-512}; PY=${PY:-python3}; W=${W:-/tmp/g18}; OUT=${OUT:-$W/out}
mkdir -p $W/subj $W/runs $W/logs
if [ ! -f $W/.unpacked ]; then
  cat $W/parts/part_* | xz -d -T16 | tar -x -C $W && touch $W/.unpacked || { echo "unpack failed"; exit 3; }
fi
export W; export PYTHONPATH=$W/gsite:$PWD HAVEFUN_CACHE_DIR=${CACHE:-$W/gstage/cache} OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
$PY -c "import torch, warp; print('torch', torch.__version__, 'warp', warp.__version__, torch.cuda.get_device_name())" 2>&1 | tail -1
left() { echo $(( LIMIT - ($(date +%s) - T0) )); }
# subjects (CPU, in parallel)
for s in $(awk '{print $1}' $JOBS | sort -u); do
  [ -f $W/subj/$s/subject.json ] && continue
  [ $(left) -lt 30 ] && { echo "skip gen $s (no time)"; continue; }
  kind=${s%%_*}; split=$(echo $s | cut -d_ -f2); idx=$((10#$(echo $s | cut -d_ -f3)))
  ( timeout $(left) $PY -m havefun.generate kind=$kind split=$split index=$idx resolution=$RES supersample=2 n_eval=24 \
      texture_resolution=1024 noise_level=1.0 out_dir=$W/subj/$s > $W/logs/gen_$s.log 2>&1 || echo "gen $s failed: $(tail -c 300 $W/logs/gen_$s.log)" ) &
done
wait; echo "subjects ready at $(( $(date +%s) - T0 )) s"
job() {  # subject name shots overrides...
  s=$1; n=$2; k=$3; shift 3; r=$W/runs/${s}.${n}.${k}; log=$W/logs/${s}.${n}.${k}.log
  [ -f $r/eval/metrics.json ] && return 0
  t=$(left); [ $t -lt 20 ] && { echo "skip $r (no time)"; return 0; }
  if [ ! -f $r/meta.json ]; then  # meta.json is written when a reconstruction finishes
    t1=$(date +%s)
    timeout $((t-10)) $PY -m havefun.reconstruct data.subject_dir=$W/subj/$s data.shots=$k out_dir=$r subject=${s%%_*} \
        preset=$PRESET device=$DEV progress=false "$@" >> $log 2>&1 \
      || { echo "stopped $s $n $k at $(( $(date +%s) - T0 )) s: $(tail -c 400 $log | tr '\n' ' ')"; return 0; }
    echo "$(( $(date +%s) - t1 )) s reconstruct" > $r.time
  fi
  t=$(( $(left) - 5 )); [ $t -lt 10 ] && { echo "skip evaluate $r (no time; the next command evaluates it)"; return 0; }
  timeout $t $PY -m havefun.evaluate run_dir=$r device=$DEV >> $log 2>&1 \
    && echo "done $s $n $k $(cat $r.time 2>/dev/null) at $(( $(date +%s) - T0 )) s" \
    || echo "stopped $s $n $k (evaluate) at $(( $(date +%s) - T0 )) s: $(tail -c 400 $log | tr '\n' ' ')"
}
while read -r line; do
  [ -z "$line" ] && continue
  while [ $(jobs -rp | wc -l) -ge $PAR ]; do sleep 2; done
  job $line &
  sleep 3
done < $JOBS
wait
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=memory.used --format=csv,noheader
# collect
mkdir -p $OUT/g18
cd $W && tar -cJf $OUT/g18/results.tar.xz --exclude='*.pt' --exclude='*.npz' --exclude='*.glb' --exclude='*.ply' --exclude='*.obj' \
  runs/*/eval/metrics.json runs/*/meta.json runs/*.time logs $(ls runs/*/losses* 2>/dev/null) 2>/dev/null
for g in runs/*/eval/eval_grid.png; do d=$(dirname $(dirname $g)); cp $g $OUT/g18/$(basename $d).png; done
$PY - <<'PY'
import json, glob, os
for m in sorted(glob.glob(os.environ['W']+'/runs/*/eval/metrics.json')):
    d = json.load(open(m))['metrics']; g = lambda k: float((d.get(k) or {}).get('mean') or 'nan')
    print(m.split('/')[-3], 'psnr %.2f masked %.2f ssim %.4f lpips %.4f chamfer %s %s' % (g('psnr'), g('psnr_masked'), g('ssim'), g('lpips'), d.get('chamfer_cm'), (open(m.replace('/eval/metrics.json','.time')).read().strip() if os.path.exists(m.replace('/eval/metrics.json','.time')) else '')))
PY
echo "total $(( $(date +%s) - T0 )) s"
