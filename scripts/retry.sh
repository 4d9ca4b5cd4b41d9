# Sourced by scripts/setup.sh: run a command again when it fails, for the steps that download.
# The package index is reached over a network that sometimes drops a long download midway (seen in CI: a 194 MB
# wheel stopped at 94 MB, and pip's own resume requests got no more bytes). A fresh attempt starts the download
# anew, which is what gets through; pip's cache keeps every file that did complete, so a retry downloads only the
# rest.
#   retry ATTEMPTS WHAT -- COMMAND [ARG]...
# Runs COMMAND up to ATTEMPTS times, waiting HARNESS_RETRY_WAIT_S (default 10) seconds times the attempt number
# in between; returns 0 on the first success, else prints an error naming WHAT and returns COMMAND's last status.
retry() {
  local attempts="$1" what="$2" n=1 rc=0
  shift 2
  [ "${1:-}" = "--" ] && shift
  while :; do
    rc=0
    "$@" || rc=$?
    [ "$rc" -eq 0 ] && return 0
    if [ "$n" -ge "$attempts" ]; then
      echo "setup: error: $what failed $n times (last exit status $rc; see the messages above)" >&2
      return "$rc"
    fi
    echo "setup: $what failed (exit status $rc), attempt $n of $attempts; trying again" >&2
    sleep $(( ${HARNESS_RETRY_WAIT_S:-10} * n ))
    n=$((n + 1))
  done
}
