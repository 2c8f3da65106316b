"""``python -m alp.cli ...`` (and ``torchrun ... -m alp.cli pretrain ...``)."""
import sys

from alp.cli import main

sys.exit(main())
