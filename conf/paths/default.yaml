# All ${hydra:...} interpolations live here. Paths never depend on the working directory except
# the default run directory, which is Hydra's (override with output_dir=... or hydra.run.dir=...).
cache_dir: ${oc.env:DMAP_CACHE_DIR,${oc.env:HOME,/tmp}/.cache/dmap}
output_dir: ${hydra:runtime.output_dir}
