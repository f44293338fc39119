"""``python -m racfmu.battery CHECK FMU RESULT WHERE WORK``: one check of the battery in a
child process of :func:`racfmu.battery.harness.run_check`.
"""

import sys

from racfmu.battery.harness import child_main

child_main(sys.argv[1:])
