"""Policies that drive the robot from `perception/tracks`: hard-coded, DBSoC and baselines.

Libraries with no Zenoh in them. `registry` creates a policy by name or loads one
from its artifact directory; every policy has `reset()` and `act(tracks) -> (v, ω)`
with its history inside. `dataset` reads demonstrations from MCAP, `train` fits
and writes artifacts (`telesocial train`).

| name | what | history | trained by |
|---|---|---|---|
| `hardcoded` | the paper's controller: closest person at ρ = 1.3 m, φ = 0 | none | — |
| `dbsoc` | ternary image → 3 conv → LSTM 200 → LSTM 100 → (v, ω) | LSTM state | TBPTT + burn-in |
| `lstm` | K = 4 people × 6 features → the same LSTM stack | LSTM state | TBPTT + burn-in |
| `conv` | the same image and conv stack, dense layers instead of LSTMs | none | frames |
| `gbr` | gradient boosting on K = 4 × T = 5 × 6 = 120 inputs | last 5 steps | sklearn |
"""
