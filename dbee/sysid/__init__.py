"""System identification on measured data: log readers, replay, residual analysis, effect identification."""
