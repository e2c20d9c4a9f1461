# Source on an offline machine: install a bundle of tools/offline_bundle.py and point Python at it.
#   source tools/offline_env.sh BUNDLE_DIR SITE_DIR
# Required wheels and the trimmed robosuite go into SITE_DIR once (a later call on the same machine reuses them);
# an optional package is installed only where its import fails. Sets PYTHONPATH (SITE_DIR, then this repo) and a
# persistent JAX compilation cache under SITE_DIR (MJX computations compile for minutes; a later process reuses them).
offline_bundle=${1:?usage: source tools/offline_env.sh BUNDLE_DIR SITE_DIR}
offline_site=${2:?usage: source tools/offline_env.sh BUNDLE_DIR SITE_DIR}
if [ ! -f "$offline_site/.installed" ]; then
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target "$offline_site" \
    "$offline_bundle"/*.whl || return 1
  tar -C "$offline_site" -xJf "$offline_bundle/robosuite_trimmed.tar.xz" || return 1
  for list in "$offline_bundle"/optional/*.txt; do
    module=$(basename "$list" .txt)
    if ! PYTHONPATH="$offline_site" python3 -c "import $module" 2>/dev/null; then
      wheels=$(for name in $(cat "$list"); do ls "$offline_bundle"/optional/"$name"-*.whl "$offline_bundle"/optional/"${name//_/-}"-*.whl 2>/dev/null; done | sort -u)
      echo "offline_env: installing $module (missing here)"
      python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target "$offline_site" $wheels || return 1
    fi
  done
  touch "$offline_site/.installed"
fi
export PYTHONPATH="$offline_site:$PWD${PYTHONPATH:+:$PYTHONPATH}"
export XLA_PYTHON_CLIENT_PREALLOCATE=false PYTHONUNBUFFERED=1
export JAX_COMPILATION_CACHE_DIR="$offline_site/jax_cache" JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=5
