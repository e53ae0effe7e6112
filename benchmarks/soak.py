"""Soak run of 10^6 batched environment steps (see recon_env/soak.py)."""

from recon_env.soak import main

if __name__ == "__main__":
    raise SystemExit(main())
