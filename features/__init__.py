"""What finished takes feed: ``acoustic`` (eGeMAPS LLDs at the mocap frames), ``motion`` (joint
angles, velocities, wrists, fingers, FK), ``synthesis`` (the synthesis-ready npz), ``analysis``
(the paper's §3.3), ``extract`` (all of it for one take). See README.md, "Hand-off"."""
