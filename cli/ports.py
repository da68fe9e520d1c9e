"""``twsbr ports``: list the serial ports a robot may be on."""

from __future__ import annotations

import argparse

from twsbr.cli.common import emit_json

__all__ = ["HELP", "add_arguments", "run", "list_ports", "KNOWN_VIDS"]

HELP = "list serial ports with their USB VID:PID (candidates for --port)"

#: USB vendor ids of the boards and USB-serial chips found on UNO-class robots.
KNOWN_VIDS = {
    0x2341: "Arduino",
    0x2A03: "Arduino (.org)",
    0x1A86: "WCH CH340",
    0x0403: "FTDI",
    0x10C4: "Silicon Labs CP210x",
    0x067B: "Prolific PL2303",
}


def list_ports(*, include_all: bool = False) -> list[dict]:
    """Serial ports as dicts: device, vid_pid, description, manufacturer, serial, candidate."""
    from serial.tools import list_ports as lp

    out = []
    for p in sorted(lp.comports(), key=lambda p: p.device):
        usb = p.vid is not None
        if not usb and not include_all:
            continue
        out.append({
            "device": p.device,
            "vid_pid": f"{p.vid:04X}:{p.pid:04X}" if usb else "",
            "description": p.description or "",
            "manufacturer": p.manufacturer or "",
            "serial": p.serial_number or "",
            "chip": KNOWN_VIDS.get(p.vid, "") if usb else "",
            "candidate": bool(usb and p.vid in KNOWN_VIDS),
        })
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--all", action="store_true", help="also list ports without USB ids (built-in UARTs)")
    parser.add_argument("--json", action="store_true", help="print the list as one JSON document")


def run(args: argparse.Namespace) -> int:
    ports = list_ports(include_all=args.all)
    if args.json:
        emit_json({"ports": ports})
        return 0
    if not ports:
        print("no USB serial port found (plug the robot in; --all lists the others)")
        return 0
    for p in ports:
        mark = "*" if p["candidate"] else " "
        print(f"{mark} {p['device']:<16} {p['vid_pid'] or '-':<10} {p['chip'] or p['manufacturer']:<22} "
              f"{p['description']}")
    if any(p["candidate"] for p in ports):
        print("* = a board or USB-serial chip found on UNO-class robots")
    return 0
