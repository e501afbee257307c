"""``magcal store check`` and ``magcal store repair``: catalog against files, and a rebuilt catalog.

``check`` prints every disagreement between the catalog and the files (one line each: code,
path, what) and exits 1 when there is any, 0 when they agree. ``repair`` rebuilds a lost or
damaged catalog from the trial files, version records, audit files, published documents and the
token snapshot (plus whatever a readable old catalog still holds), moves the old catalog aside,
and prints what it restored and what it could not. Neither opens the store the usual way
(which refuses a missing catalog); see :mod:`storage.repair`.

May import: storage, services.keyring and config.settings (lazily), the standard library.
"""

from __future__ import annotations

EXIT_OK, EXIT_DISAGREES = 0, 1


def cmd_store(args, out) -> int:
    # storage loads in ~1.5 s (DuckDB, pyarrow, scipy): not for --help, config, vehicle-sync
    from storage.repair import check_store, repair_store

    if args.store_command == "check":
        report = check_store(args.home_path)
        if report.signing_keys is not None:
            # cryptography and config.settings: the key files are read only when the catalog was
            from config.settings import get_settings
            from services.keyring import check_keys
            for code, path, detail in check_keys(report.home, report.signing_keys, get_settings()):
                report.add(code, path, detail)
        checked = ", ".join(f"{n} {what}" for what, n in report.checked.items())
        text = [f.line() for f in report.findings]
        text.append(f"store {report.home}: " + ("catalog and files agree" if report.ok else
                                                  f"{len(report.findings)} disagreement(s)") + f" ({checked})")
        out.result(report.to_dict(), "\n".join(text))
        return EXIT_OK if report.ok else EXIT_DISAGREES
    report = repair_store(args.home_path)
    out.result(report.to_dict(), "\n".join(report.lines()))
    return EXIT_OK


def add_store_command(sub, common) -> None:
    """Register ``magcal store check|repair`` on the CLI's sub-parsers (``common``: --home, --json)."""
    p = sub.add_parser("store", parents=[common], help="check the catalog against the files, or rebuild it",
                       description="check the catalog against the files, or rebuild a lost or damaged catalog")
    p.set_defaults(func=cmd_store)
    ssub = p.add_subparsers(dest="store_command", required=True, metavar="ACTION")
    ssub.add_parser("check", parents=[common], help="print what disagrees between catalog and files; exit 1 if any")
    ssub.add_parser("repair", parents=[common], help="rebuild a lost or damaged catalog from the files (the old one "
                    "is moved aside, never deleted)")
