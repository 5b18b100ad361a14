# @package _global_
# The paper's full method with the default (fast) schedule. The defaults of reconstruct.yaml
# already select it; this overlay exists so sweeps can name it next to the ablations.
