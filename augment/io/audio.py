"""Reading and writing audio files: mono check, rate check, truncated WAVs, silence and clipping rules."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np
import soundfile as sf

from ..constants import SILENCE_PEAK_DBFS
from ..errors import OvaugError, output_error
from ..io.atomic import atomic_open

CLIP_LEVEL = 0.9999  # |x| at or above this counts as a clipped sample (full scale = 1)

CLIP_MAX_FRACTION = 0.001  # more clipped samples than this fraction make an input unusable

class AudioError(OvaugError, ValueError):
    """An audio file that cannot be used; the message names the file and the cause."""

def unreadable_cause(path, exc: BaseException) -> str:
    """Why libsndfile could not open ``path``, in words: an empty (0-byte) file is named as one
    (libsndfile says only "Format not recognised"), else its message."""
    try:
        if os.path.getsize(path) == 0:
            return "an empty file: 0 bytes"
    except OSError:
        pass
    return f"{type(exc).__name__}: {exc}"


def read_mono(path: str | os.PathLike, expect_fs: int | None = None, downmix: bool = False,
              start: int | None = None, stop: int | None = None) -> tuple[np.ndarray, int]:
    """Read a mono audio file as float64 with checks that name the file and the cause.

    ``downmix`` (``[corpus] downmix``, speech files): a file with several channels is read as the
    mean of its channels (full scale stays full scale), instead of being refused.

    ``start`` / ``stop`` (samples) read only that part of the file (``soundfile`` seeks: the rest
    is never decoded into memory); the checks then apply to the part, and messages name it
    (``file [start, stop)``).

    Raises:
        AudioError: missing, unreadable or truncated file (also a WAV whose ``data`` chunk
            promises more bytes than the file holds), more than one channel, empty, NaN/Inf,
            all-zero, silent (peak below ``SILENCE_PEAK_DBFS``), constant (DC only) or clipped
            audio (> 0.1 % of the samples at full scale), or a sampling rate other than ``expect_fs``.
    """
    p = Path(path)
    if not p.is_file():
        raise AudioError(f"{p}: audio file not found")
    if p.suffix.lower() == ".wav":
        check_wav_data_size(p)
    crop = start is not None or stop is not None
    try:
        with sf.SoundFile(p) as f:
            declared, fs = f.frames, f.samplerate
            if crop:
                a, b = int(start or 0), int(declared if stop is None else stop)
                if not 0 <= a < b <= declared:
                    raise AudioError(f"{p}: samples [{a}, {b}) are not inside the file's {declared}")
                f.seek(a)
                x = f.read(b - a, dtype="float64", always_2d=True)
            else:
                x = f.read(dtype="float64", always_2d=True)
    except AudioError:
        raise
    except Exception as e:  # soundfile raises LibsndfileError / RuntimeError / TypeError
        raise AudioError(f"{p}: unreadable audio ({unreadable_cause(p, e)})") from None
    want = (b - a) if crop else declared
    if 0 < want and len(x) < want:
        raise AudioError(f"{p}: truncated audio: the header declares {declared} samples, "
                         f"{len(x) + (a if crop else 0)} could be read")
    if x.shape[1] != 1 and not downmix:
        raise AudioError(f"{p}: expected mono audio, found {x.shape[1]} channels "
                         "(speech: set [corpus] downmix = true to take the mean of the channels)")
    x = x[:, 0] if x.shape[1] == 1 else np.mean(x, axis=1)
    if expect_fs is not None and fs != expect_fs:
        raise AudioError(f"{p}: sampling rate {fs} Hz, expected {expect_fs} Hz")
    check_signal(x, f"{p} [{a}, {b})" if crop else str(p))
    return x, int(fs)

def check_signal(x: np.ndarray, where: str) -> None:
    """The content checks of :func:`read_mono` on samples ``x`` (shape (N,)); ``where`` names
    them in the message. Raises :class:`AudioError`."""
    if x.size == 0:
        raise AudioError(f"{where}: audio file is empty")
    if not np.all(np.isfinite(x)):
        raise AudioError(f"{where}: audio contains NaN or Inf samples")
    if not np.any(x):
        raise AudioError(f"{where}: audio is all zeros")
    floor = 10.0 ** (SILENCE_PEAK_DBFS / 20)
    peak = float(np.max(np.abs(x)))
    if peak < floor:
        raise AudioError(
            f"{where}: silent input: peak {20 * np.log10(peak):.1f} dBFS, below the {SILENCE_PEAK_DBFS:g} dBFS minimum"
        )
    if float(np.max(np.abs(x - np.mean(x)))) < floor:
        raise AudioError(
            f"{where}: constant (DC-only) signal: every sample is {np.mean(x):.4f} "
            f"(variation below {SILENCE_PEAK_DBFS:g} dBFS)"
        )
    clipped = np.count_nonzero(np.abs(x) >= CLIP_LEVEL)
    if clipped > CLIP_MAX_FRACTION * len(x) and clipped >= 3:
        raise AudioError(
            f"{where}: clipped input: {clipped} samples ({100 * clipped / len(x):.2f} %) at full scale "
            f"(more than {100 * CLIP_MAX_FRACTION:g} % allowed)"
        )

SCAN_BLOCK_FRAMES = 1000  # energy frames per block of scan_mono (10 s of audio at 10 ms frames)

def scan_mono(path: str | os.PathLike, on_block: Callable[[np.ndarray, int], None],
              frame_s: float = 0.01) -> tuple[int, int]:
    """Read a mono file block by block, never more than :data:`SCAN_BLOCK_FRAMES` frames of
    ``frame_len = round(frame_s * fs)`` samples in memory: ``on_block(samples, frame_len)`` for each
    block (float64, shape (n,); every block but the last holds whole frames). Returns ``(fs Hz,
    samples)``.

    The whole file passes the checks of :func:`read_mono` (same messages): missing, unreadable,
    truncated, not mono, empty, NaN/Inf, all zeros, silent, constant, clipped.
    """
    p = Path(path)
    if not p.is_file():
        raise AudioError(f"{p}: audio file not found")
    if p.suffix.lower() == ".wav":
        check_wav_data_size(p)
    floor = 10.0 ** (SILENCE_PEAK_DBFS / 20)
    n, total, lo, hi, peak, clipped = 0, 0.0, np.inf, -np.inf, 0.0, 0
    try:
        with sf.SoundFile(p) as f:
            declared, fs = f.frames, int(f.samplerate)
            if f.channels != 1:
                raise AudioError(f"{p}: expected mono audio, found {f.channels} channels")
            flen = max(1, int(round(frame_s * fs)))
            for block in f.blocks(blocksize=flen * SCAN_BLOCK_FRAMES, dtype="float64", always_2d=True):
                x = block[:, 0]
                if not np.all(np.isfinite(x)):
                    raise AudioError(f"{p}: audio contains NaN or Inf samples")
                on_block(x, flen)
                n += len(x)
                total += float(np.sum(x))
                lo, hi = min(lo, float(x.min())), max(hi, float(x.max()))
                peak = max(peak, float(np.max(np.abs(x))))
                clipped += int(np.count_nonzero(np.abs(x) >= CLIP_LEVEL))
    except AudioError:
        raise
    except Exception as e:  # soundfile raises LibsndfileError / RuntimeError / TypeError
        raise AudioError(f"{p}: unreadable audio ({unreadable_cause(p, e)})") from None
    if 0 < declared and n < declared:
        raise AudioError(f"{p}: truncated audio: the header declares {declared} samples, {n} could be read")
    if n == 0:
        raise AudioError(f"{p}: audio file is empty")
    if peak == 0.0:
        raise AudioError(f"{p}: audio is all zeros")
    if peak < floor:
        raise AudioError(
            f"{p}: silent input: peak {20 * np.log10(peak):.1f} dBFS, below the {SILENCE_PEAK_DBFS:g} dBFS minimum"
        )
    mean = total / n
    if max(hi - mean, mean - lo) < floor:
        raise AudioError(
            f"{p}: constant (DC-only) signal: every sample is {mean:.4f} (variation below {SILENCE_PEAK_DBFS:g} dBFS)"
        )
    if clipped > CLIP_MAX_FRACTION * n and clipped >= 3:
        raise AudioError(
            f"{p}: clipped input: {clipped} samples ({100 * clipped / n:.2f} %) at full scale "
            f"(more than {100 * CLIP_MAX_FRACTION:g} % allowed)"
        )
    return fs, n

def check_wav_data_size(p: Path) -> None:
    """AudioError if the RIFF ``data`` chunk of WAV ``p`` declares more bytes than the file holds.

    libsndfile silently reads a truncated WAV as a shorter one, so the header is parsed here.
    A size of 0 or 0xFFFFFFFF (streaming writers that never patch the header) is not truncation.
    Files that are not little-endian RIFF/WAVE (RF64, RIFX, ...) are left to libsndfile.
    """
    import struct

    try:
        with open(p, "rb") as fh:
            head = fh.read(12)
            if len(head) < 12 or head[:4] != b"RIFF" or head[8:12] != b"WAVE":
                return
            size_on_disk = os.fstat(fh.fileno()).st_size
            block_align = 0
            while True:
                chunk = fh.read(8)
                if len(chunk) < 8:
                    return
                cid, csize = chunk[:4], struct.unpack("<I", chunk[4:])[0]
                if cid == b"fmt " and csize >= 16:
                    fmt = fh.read(16)
                    if len(fmt) < 16:
                        return
                    block_align = struct.unpack("<H", fmt[12:14])[0]
                    fh.seek(csize - 16 + (csize & 1), os.SEEK_CUR)
                elif cid == b"data":
                    present = size_on_disk - fh.tell()
                    if csize in (0, 0xFFFFFFFF) or csize <= present:
                        return
                    if block_align:
                        raise AudioError(
                            f"{p}: truncated audio: the WAV header declares {csize // block_align} samples "
                            f"({csize} bytes), the file holds {max(present, 0) // block_align}"
                        )
                    raise AudioError(
                        f"{p}: truncated audio: the WAV header declares {csize} bytes of samples, "
                        f"the file holds {max(present, 0)}"
                    )
                else:
                    fh.seek(csize + (csize & 1), os.SEEK_CUR)
    except OSError as e:
        raise AudioError(f"{p}: unreadable audio ({e.strerror or e})") from None

def write_audio_atomic(path: Path, x: np.ndarray, fs: int, subtype: str = "PCM_24") -> None:
    """Write FLAC/WAV atomically (never a partial file); the format follows the suffix.

    The file is encoded in memory and then written, so a failing write (a full disk) raises a
    plain ``OSError`` here rather than inside libsndfile's callbacks (where soundfile turns it
    into an ``AssertionError`` or ignores it); either becomes an
    :class:`~augment.errors.OutputError` naming ``path``.
    """
    import errno
    import io

    try:
        buf = io.BytesIO()
        try:
            sf.write(buf, np.clip(x, -1.0, 1.0), fs, subtype=subtype, format=Path(path).suffix[1:].upper())
        except AssertionError:  # soundfile's check that every frame was written
            raise OSError(errno.EIO, "short write: fewer samples written than given") from None
        with atomic_open(path, "wb") as fh:
            fh.write(buf.getbuffer())
    except OSError as e:
        raise output_error(e, path) from None
