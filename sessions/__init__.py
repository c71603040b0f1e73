"""A capture session by its protocol: ``protocol`` (TOML files and the model), ``topics`` (the topic
list and its draw), ``runner`` (the state machine the operator follows), ``journal`` (what a
resume continues from), ``osc`` (cues out, remote control in). See README.md, "Sessions"."""
