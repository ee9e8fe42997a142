# Environment for the rules when run with --software-deployment-method conda.
# The default (make demo) runs the rules in the repository's .venv instead.
channels:
  - conda-forge
dependencies:
  - python=3.11
  - pip
  - pip:
      - -r ../../requirements.lock
      - -e ../..
