"""``dmc eval``: evaluate an exported policy (a run folder or a policy file) in any domain."""

from __future__ import annotations

from dmc.commands import add_force, non_negative_int, positive_int, print_json


def register(sub) -> None:
    p = sub.add_parser("eval", help="evaluate an exported policy (a run folder or a .safetensors file) in a domain")
    p.add_argument("policy", metavar="POLICY", help="a run folder (its policy.safetensors) or a policy .safetensors file")
    p.add_argument("--domain", help="e.g. hopper-gravity or hopper-source (default: the run's target domain)")
    p.add_argument("--episodes", type=positive_int, help="episodes (default: the run's evaluation episodes)")
    p.add_argument("--seed", type=non_negative_int, help="episode i starts from reset(seed=S+i) (default: 100000, "
                   "the training loop's evaluation seed, so the run's settings reproduce its evaluations)")
    p.add_argument("--best", action="store_true", help="the run folder's best-evaluated actor (policy_best.safetensors)")
    p.add_argument("--video", metavar="FILE.mp4", help="also film one episode (evaluation episode 0's start) "
                   "offscreen (MUJOCO_GL=egl or osmesa; needs imageio-ffmpeg: pip install 'dmc[video]')")
    add_force(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=eval_cmd)


def _is_mp4(path) -> bool:
    """An ISO media file (``ftyp`` box first), as ``record_video`` writes."""
    with open(path, "rb") as f:  # check_output has made sure it is a regular file
        return f.read(12)[4:8] == b"ftyp"


VIDEO_FILE = ("an mp4 video", _is_mp4)


def eval_cmd(args) -> int:
    from dmc.errors import DmcError
    from dmc.paths import check_output
    from dmc.policy import evaluate, load_policy, record_video, video_encoder

    if args.video and not args.video.lower().endswith(".mp4"):
        raise DmcError(f"--video {args.video}: expected a file name ending in .mp4")
    if args.video:
        check_output(args.video, {"POLICY": args.policy}, "--video", force=args.force, kind=VIDEO_FILE)
    policy = load_policy(args.policy, best=args.best)
    if args.video:
        video_encoder()  # a missing encoder is said before any episode runs
    result = evaluate(policy, args.domain, args.episodes, args.seed)
    if args.video:
        result["video"] = record_video(policy, result["domain"], args.video, seed=result["seed"])
    if args.json:
        print_json(result)
        return 0
    step = f", step {result['step']}" if result["step"] is not None else ""
    print(f"{result['policy']} ({result['which'] or 'policy'}{step}) in {result['domain']}, "
          f"{result['episodes']} episode{'s' if result['episodes'] > 1 else ''} from seed {result['seed']}:")
    print(f"return {result['return_mean']:.1f} ± {result['return_std']:.1f}, "
          f"normalized score {result['normalized']:.1f} ± {result['normalized_std']:.1f}; "
          f"mean length {result['length_mean']:.0f} steps, {result['falls']} of {result['episodes']} fell")
    if args.video:
        v = result["video"]
        print(f"video: {v['video']} ({v['frames']} frames at {v['fps']} fps, episode return {v['return']:.1f})")
    return 0
