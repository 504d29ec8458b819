"""dbee: energy-aware control of the DoubleBee hybrid aerial-ground robot on Newton + Warp."""
