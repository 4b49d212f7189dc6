"""The recording layout both sides share: what the importers read and the simulator's
recorder writes.

- ``rig``: rig profiles (``rigs/*.toml``): the topics of each camera, pose, joints and
  logged values, and the custom message definitions (``msg/*.msg``) they use;
- ``typestore``: the message types those definitions make, for reading and writing;
- ``manifest``: a dataset's ``manifest.toml``, the recordings with method and condition;
- ``METADATA_NAME``: the name under which an MCAP file keeps a trial's metadata.
"""

METADATA_NAME = "mts_trial"
