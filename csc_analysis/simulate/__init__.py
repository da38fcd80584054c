"""Simulation of the closed loop (Section IV) and of its parts.

* :mod:`.closed_loop` -- Monte Carlo of the loop of Fig. ``ControlScheme``: r-bit
  quantisation, exponential uplink/downlink delays, loss when D_c > D_c,max, the
  delay-compensated command sequence, ``StateFunc``; vectorised over trials.
* :mod:`.moments` -- exact second moments E[X_t X_t'] of the loss-only model (no
  quantisation, no delay), the reference the Monte Carlo is held against.
* :mod:`.floor` -- the stationary second moment the quantizer's error leaves behind (white
  noise model, exact for the dithered loop), batched over gains.
* :mod:`.packet_queue`, :mod:`.qos` -- packet-level tandem queues (another issue).

Nothing is imported eagerly here: import the submodule you need.
"""
