#!/usr/bin/env python3
"""pycanopen_homing - python-canopen's CiA 402 master homes the virtual rotor (issue 10).

    python3 sim/tests/pycanopen_homing.py --interface vcan0 --node N --eds sim/virtual-rotor.eds \
        --method 35 --offset COUNTS

Run by sim/tests/can_commission.rs against a `virtual-rotor` process. The master is
python-canopen's `BaseNode402` (canopen.profiles.p402), software not written here: its state
machine walk, its mode switch and its `homing()` read the rotor's statusword by CiA 402's
homing table as python-canopen understands it. Steps: wait for the rotor's heartbeat, read
the PDO configuration, start a SYNC producer, NMT start, write 0x6098 and 0x607C
by SDO, `homing()`, read 0x6064 by SDO, switch the power stage off and go back to
pre-operational. Prints one JSON object: {"homed": bool, "position": int, "op_mode": str,
"statusword": int}; exits 0 when the script ran to the end (the caller judges the values),
1 on an exception (printed).
"""

import argparse
import json
import logging
import sys
import time

import canopen
from canopen.profiles.p402 import BaseNode402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--interface", default="vcan0")
    ap.add_argument("--node", type=int, required=True)
    ap.add_argument("--eds", required=True)
    ap.add_argument("--method", type=int, default=35)
    ap.add_argument("--offset", type=int, default=0)
    # SYNC period of the master. Slow on purpose: python-canopen's homing() judges the first
    # TPDO1 it receives after its start command, and a receive thread that lags (an emulated
    # CPU) could hand it one sent before the start (statusword "not started" reads as
    # 'INTERRUPTED'); at 50 ms the queue is drained between SYNCs. The lockstep rotor takes any
    # SYNC rate.
    ap.add_argument("--period", type=float, default=0.05)
    a = ap.parse_args()
    # python-canopen says why homing() returned False only in its log.
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    logging.getLogger("canopen.profiles.p402").setLevel(logging.INFO)

    network = canopen.Network()
    network.connect(interface="socketcan", channel=a.interface)
    node = BaseNode402(a.node, a.eds)
    # The VM these run in emulates its CPU: python-canopen's defaults (0.2 … 0.8 s) are for a
    # real machine.
    node.TIMEOUT_CHECK_TPDO = 2.0
    node.TIMEOUT_SWITCH_OP_MODE = 5.0
    node.TIMEOUT_SWITCH_STATE_FINAL = 10.0
    node.TIMEOUT_SWITCH_STATE_SINGLE = 5.0
    node.sdo.RESPONSE_TIMEOUT = 2.0
    network.add_node(node)
    try:
        # The rotor boots pre-operational and sends heartbeats (0x1017 = 100 ms). (Not an NMT
        # reset and wait_for_bootup(): its boot-up can come before python-canopen listens.)
        node.nmt.wait_for_heartbeat(10)
        node.setup_402_state_machine(read_pdos=True)
        network.sync.start(a.period)
        node.nmt.state = "OPERATIONAL"
        time.sleep(0.1)
        node.sdo[0x6098].raw = a.method
        node.sdo[0x607C].raw = a.offset
        homed = node.homing(timeout=10)
        position = node.sdo[0x6064].raw
        op_mode = node.op_mode
        statusword = node.statusword
        node.state = "SWITCH ON DISABLED"
        node.nmt.state = "PRE-OPERATIONAL"
        print(
            json.dumps(
                {
                    "homed": bool(homed),
                    "position": int(position),
                    "op_mode": op_mode,
                    "statusword": int(statusword),
                }
            )
        )
        return 0
    except Exception as e:  # reported to the caller, who fails the test with it
        print(f"pycanopen_homing: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    finally:
        network.sync.stop()
        network.disconnect()


if __name__ == "__main__":
    sys.exit(main())
