"""``dmc data info|check|make|export|fetch``: inspect, validate, generate, convert and fetch datasets."""

from __future__ import annotations

import sys

from dmc.commands import MADE_DATASET, add_force, non_negative_int, positive_int, print_json


def register(sub) -> None:
    p = sub.add_parser("data", help="inspect, validate and make datasets")
    dsub = p.add_subparsers(dest="data_command", required=True)

    info = dsub.add_parser("info", help="sizes, dims, episodes and per-episode returns")
    info.add_argument("file")
    info.add_argument("--domain", help="also check the widths against this domain")
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=run_info)

    check = dsub.add_parser("check", help="validate against a domain and measure one-step dynamics fidelity")
    check.add_argument("file")
    check.add_argument("--domain", required=True)
    check.add_argument("--sample", type=positive_int, default=5000, help="transitions to simulate (default 5000)")
    check.add_argument("--seed", type=non_negative_int, default=0)
    check.add_argument("--json", action="store_true")
    check.set_defaults(func=run_check)

    make = dsub.add_parser("make", help="roll out a behaviour policy into a D4RL-format file")
    make.add_argument("--domain", required=True)
    make.add_argument("--quality", required=True)
    make.add_argument("--size", type=positive_int, help="transitions (default: the quality's D4RL size)")
    make.add_argument("--episodes", type=positive_int, help="whole episodes instead of --size")
    make.add_argument("--seed", type=non_negative_int, default=0)
    make.add_argument("--out", help="output .hdf5/.h5 (HDF5) or .npz, by its extension, or minari:ID (a Minari "
                      "dataset in Minari's local root; pip install 'dmc[minari]') (default: into the cache)")
    add_force(make)
    make.add_argument("--json", action="store_true")
    make.set_defaults(func=run_make)

    export = dsub.add_parser("export", help="write a dataset file as a Minari dataset")
    export.add_argument("file", help="a dataset file dmc reads (.hdf5, .h5, .npz)")
    export.add_argument("--minari", required=True, metavar="ID", help="the Minari dataset id, e.g. dmc/hopper-gravity/medium-v0")
    export.add_argument("--domain", help="the domain the data was made in (default: the file's metadata/domain)")
    export.add_argument("--force", action="store_true", help="replace a Minari dataset of that id")
    export.add_argument("--json", action="store_true")
    export.set_defaults(func=run_export)

    fetch = dsub.add_parser("fetch", help="get the published target files (otdf: the paper's 24 target datasets), "
                            "sha256-checked")
    fetch.add_argument("collection", choices=["otdf"], help="otdf: the OTDF authors' 24 target files")
    fetch.add_argument("--from", dest="source", metavar="DIR",
                       help="copy from this folder (default: download from github.com/dmksjfl/OTDF, pinned commit)")
    fetch.add_argument("--only", metavar="PATTERN", help="a glob on the file name, e.g. 'hopper_*'")
    fetch.add_argument("--to", dest="dest", metavar="DIR",
                       help="destination folder (default $DMC_TARGET_DIR, else $DMC_HOME/targets/otdf)")
    fetch.add_argument("--quiet", action="store_true", help="no progress bar")
    fetch.add_argument("--json", action="store_true", help="print the summary as JSON")
    fetch.set_defaults(func=run_fetch)


def run_info(args) -> int:
    from dmc.data import load, summarize

    s = summarize(load(args.file, domain=args.domain))
    if args.json:
        print_json(s)
        return 0
    r = s["returns"]
    print(f"{s['file']}\n  transitions {s['n']}  obs {s['obs_dim']}  actions {s['action_dim']}")
    print(f"  episodes {s['episodes']} (+{s['partial_episodes']} cut short by the end of the file)  "
          f"terminals {s['terminals']}  timeouts {s['timeouts']}")
    print(f"  return  min {r['min']:.2f}  max {r['max']:.2f}  mean {r['mean']:.2f}  std {r['std']:.2f}")
    return 0


def run_check(args) -> int:
    from dmc.data import fidelity, load
    from dmc.domains import get_domain

    get_domain(args.domain)  # an unknown name fails before the file is read
    data = load(args.file, domain=args.domain)
    res = fidelity(data, args.domain, sample=args.sample, seed=args.seed)
    # a source domain has no other domain to compare with: the verdict is absolute (float32 rounding)
    own = res["domain"] == res["source_domain"]
    res["ok"] = res["target_error"] < ABSOLUTE_MATCH if own else res["target_error"] < 0.5 * res["source_error"]
    if args.json:
        print_json(res)
        return 0
    print(f"{res['file']}: {res['n']} transitions, median one-step MAE")
    print(f"  under {res['domain']:<22} {res['target_error']:.3e}")
    verdict = "matches" if res["ok"] else "does NOT clearly match"
    if own:
        print(f"  the data {verdict} {res['domain']} (a source domain: its one-step error against "
              f"{ABSOLUTE_MATCH:.0e}, float32 rounding)")
        return 0
    print(f"  under {res['source_domain']:<22} {res['source_error']:.3e}")
    print(f"  ratio {res['ratio']:.3f}: the data {verdict} {res['domain']}")
    return 0


ABSOLUTE_MATCH = 1e-5  # a made or published file replays at ~1e-7 in its own domain (docs/domains-and-data.md)


def run_make(args) -> int:
    from dmc.behavior.make import make_dataset, out_format
    from dmc.data.minari_io import MINARI_PREFIX, is_minari_spec
    from dmc.paths import check_output

    minari_id = args.out[len(MINARI_PREFIX):] if is_minari_spec(args.out) else None
    if args.out and minari_id is None:
        out_format(args.out)  # a folder or a wrong extension is said first
        check_output(args.out, {}, force=args.force, kind=MADE_DATASET)
    path, summary = make_dataset(args.domain, args.quality, size=args.size, episodes=args.episodes,
                                 seed=args.seed, out=None if minari_id is not None else args.out,
                                 progress=not args.json and sys.stderr.isatty())  # a bar for a person, not a log
    if minari_id is not None:  # made into the cache as usual, then written as the Minari dataset
        path = _to_minari(path, minari_id, args.domain, args.force)
    if args.json:
        print_json({"path": str(path), **summary})
    else:
        r = summary["returns"]
        print(f"wrote {path}: {summary['n']} transitions, {summary['episodes']} episodes, "
              f"return mean {r['mean']:.1f} (min {r['min']:.1f}, max {r['max']:.1f})")
    return 0


def _to_minari(path, dataset_id: str, domain: str | None, force: bool):
    from dmc.data import load
    from dmc.data.minari_io import write_minari

    return write_minari(load(path, domain=domain), dataset_id, domain=domain, force=force)


def run_export(args) -> int:
    from dmc.data import load, summarize
    from dmc.data.minari_io import MINARI_PREFIX

    folder = _to_minari(args.file, args.minari, args.domain, args.force)
    s = summarize(load(MINARI_PREFIX + args.minari, domain=args.domain))  # read back: what a user will read
    if args.json:
        print_json({"path": str(folder), "dataset_id": args.minari, **s})
    else:
        print(f"wrote {folder}: {s['n']} transitions, {s['episodes']} episodes (minari:{args.minari})")
    return 0


def run_fetch(args) -> int:
    from dmc.data.otdf import fetch, fetch_problems
    from dmc.errors import DmcError

    summary = fetch(args.source, only=args.only, dest=args.dest, progress=not (args.quiet or args.json))
    if args.json:
        print_json(summary)
    else:
        verb = "copied" if args.source else "downloaded"
        print(f"{summary['dest']}: {verb} {len(summary['written'])}, already present {len(summary['skipped'])}, "
              f"refused {len(summary['refused'])}, missing {len(summary['missing'])}, "
              f"failed {len(summary['failed'])} (from {summary['source']})")
        for name in summary["written"]:
            print(f"  {verb:<10} {name}")
    problems = fetch_problems(summary)
    if problems:
        raise DmcError(problems)
    return 0
