"""Videos of frames: .mp4 (H.264 through imageio-ffmpeg's ffmpeg) or .gif (Pillow), written
atomically."""

from pathlib import Path

import numpy as np

from meshprep.infra.atomic import atomic_path


def write_video(path, frames, fps):
    """Frames (uint8 (H, W, 3), one size) to .mp4 (H.264 through imageio-ffmpeg's ffmpeg) or
    .gif (Pillow), atomically."""
    suffix = Path(path).suffix.lower()
    with atomic_path(path) as tmp:
        if suffix == ".gif":
            from PIL import Image

            images = [Image.fromarray(f) for f in frames]
            images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:], duration=int(1000 / fps),
                           loop=0)
        else:
            import imageio_ffmpeg

            h, w = frames[0].shape[:2]
            even = [f[: h - h % 2, : w - w % 2] for f in frames]  # yuv420p wants even sizes
            writer = imageio_ffmpeg.write_frames(str(tmp), (w - w % 2, h - h % 2), fps=fps, codec="libx264",
                                                 pix_fmt_out="yuv420p", macro_block_size=1,
                                                 output_params=["-f", "mp4"], ffmpeg_log_level="error")
            writer.send(None)
            for f in even:
                writer.send(np.ascontiguousarray(f))
            writer.close()
