#!/bin/bash
# bench/upload_memory/measure.sh MODE [MAXMB]: what an upload costs the
# server (docs/DEMOS.md, "What demos cost in memory"). Starts
# target/release/irl-server (--max-upload-mb MAXMB, 128 by default) on a
# fresh data directory, makes the upload MODE names, and prints the
# server's idle RSS, its peak (VmHWM) and its RSS 5 s after (the job lives
# on: no worker runs it). MODE: grpc114, grpc40 (irl submit of a 114 or
# 40 MB CartPole demo file, GAIL), grpc4x114 (four at once), over (run
# with MAXMB 50: refused), console114s (the console's streamed form),
# console114 (its JSON form), consoleover (streamed, MAXMB 50).
# Run from anywhere; files go to $OUT (/tmp/upload-memory).
set -u
MODE=$1; MAXMB=${2:-128}
HERE=$(cd "$(dirname "$0")" && pwd)
BIN=$HERE/../../target/release
PY=${PYTHON:-$HERE/../../.venv-test/bin/python}
OUT=${OUT:-/tmp/upload-memory}
mkdir -p "$OUT" && cd "$OUT"
for mb in 114 40; do
  [ -f d$mb.safetensors ] || "$PY" "$HERE/make_demos.py" $mb d$mb.safetensors
  sed -e "s#path = .*#path = \"d$mb.safetensors\"#" -e '/^\[expert/,$d' "$HERE/../../examples/gail-cartpole.toml" > job$mb.toml
done
rm -rf data-$MODE; mkdir data-$MODE
$BIN/irl-server --listen 127.0.0.1:0 --http-listen 127.0.0.1:0 --print-address --data-dir data-$MODE --max-upload-mb $MAXMB > srv-$MODE.out 2> srv-$MODE.err &
PID=$!
for i in $(seq 100); do grep -q "listening on" srv-$MODE.out && break; sleep 0.1; done
ADDR=$(grep -o "listening on .*" srv-$MODE.out | awk '{print $3}')
sleep 1
HTTP=$(grep -o "web console at http://[^/]*" srv-$MODE.err | sed 's#.*http://##' | head -1)
rss() { awk "/^$1:/{print int(\$2/1024)}" /proc/$PID/status; }
IDLE=$(rss VmRSS)
T0=$(date +%s.%N)
case $MODE in
  grpc114) $BIN/irl submit job114.toml --server http://$ADDR ;;
  grpc4x114) P=""; for k in 1 2 3 4; do $BIN/irl submit job114.toml --server http://$ADDR & P="$P $!"; done; wait $P ;;
  grpc40) $BIN/irl submit job40.toml --server http://$ADDR ;;
  over) $BIN/irl submit job114.toml --server http://$ADDR ;;
  console114) "$PY" -c "
import base64, json, sys
spec = open('job114.toml').read().replace('[demos]\npath = \"d114.safetensors\"\n', '[demos]\n')
json.dump({'spec_toml': spec, 'demos_base64': base64.b64encode(open('d114.safetensors','rb').read()).decode()}, open('console114.json','w'))"
     T0=$(date +%s.%N)
     curl -s -o /dev/stderr -w '%{http_code}\n' -H 'x-irl-console: 1' -H 'content-type: application/json' --data-binary @console114.json http://$HTTP/api/jobs ;;
  console114s) sed '/^path = /d' job114.toml > spec114.toml; cat spec114.toml d114.safetensors > console114.bin
     T0=$(date +%s.%N)
     curl -s -o /dev/stderr -w '%{http_code}\n' -H 'x-irl-console: 1' -H 'content-type: application/octet-stream' --data-binary @console114.bin "http://$HTTP/api/jobs?spec_bytes=$(stat -c %s spec114.toml)" ;;
  consoleover) sed '/^path = /d' job114.toml > spec114.toml; cat spec114.toml d114.safetensors > console114.bin
     T0=$(date +%s.%N)
     curl -s -o /dev/stderr -w '%{http_code}\n' -H 'x-irl-console: 1' -H 'content-type: application/octet-stream' --data-binary @console114.bin "http://$HTTP/api/jobs?spec_bytes=$(stat -c %s spec114.toml)" ;;
esac
T1=$(date +%s.%N)
sleep 5
PEAK=$(rss VmHWM)
KEPT=$(rss VmRSS)
echo "$MODE: idle ${IDLE} MB, peak ${PEAK} MB (+$((PEAK-IDLE))), kept ${KEPT} MB (+$((KEPT-IDLE))), submit took $(echo "$T1 - $T0" | bc) s"
kill $PID; wait $PID 2>/dev/null
