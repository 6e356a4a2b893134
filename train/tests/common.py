"""Helpers shared by the trainer tests."""

from gucr_train.config import TrainConfig


def tiny_config(tiny_city, tiny_cache, out, **kw) -> TrainConfig:
    """The smallest configuration that trains on the tiny city's cache (64x32 input, stride 4), plus ``kw``."""
    base = dict(
        data=str(tiny_city / "database"), map=str(tiny_city / "city.gmap"), cache=str(tiny_cache), out=str(out),
        input_width=64, input_height=32, output_stride=4, tiny_width=8, head_channels=16, batch_size=4,
        holdout_every=10, lr=3e-3, quiet=True, threads=1, posenet_warmup=0.0,
    )
    base.update(kw)
    return TrainConfig(**base)
