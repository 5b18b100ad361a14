from dmap.body import cache_dirs  # noqa: F401  (cheap: anny, warp and newton load on first use)
