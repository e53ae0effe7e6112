"""Soak run of 10^6 batched environment steps (see recon_env/eval/soak.py)."""

from recon_env.eval.soak import main

if __name__ == "__main__":
    raise SystemExit(main())
