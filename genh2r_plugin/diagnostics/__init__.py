"""Probes a researcher runs on datasets and checkpoints, as subcommands of ``genh2r-diagnose``.

Each answers one question about why a policy does or does not take the object:

- ``predictability``: how well can a privileged-state MLP predict a dataset's labels on held-out episodes?
- ``labels``: how noisy are the labels (DART against clean), and where would the grasp rule fire on the
  expert's own clouds?
- ``rollout``: where does a checkpoint leave its expert's path on the scenes of its own demonstrations?
- ``grasp-rule``: does the policy's grasp rule grasp and hold when the expert drives?
- ``memoryless``: what does executing the state-based labels closed loop reach (the imitation ceiling)?
- ``label-twin``: the twin of a ``--labels replan`` dataset with the expert's plan labels.

They share one dataset reader (``dataset.py``) and use the policy's public hooks only.
"""
