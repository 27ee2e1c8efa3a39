"""mzdpd.io: H5MD trajectories and model files, atomic output files and their errors (the
plumbing every stage writes through; the exporters to other engines are mzdpd.export)."""
