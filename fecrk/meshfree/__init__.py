"""Meshfree approximation: RK shape functions (:mod:`.rk`), FE/RK coupling and conversion
(:mod:`.coupling`) and variationally consistent RK gradients (:mod:`.vci`)."""
