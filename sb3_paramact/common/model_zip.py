"""Reading the members of an SB3 model zip of unknown origin within size limits.

A zip member may declare gigabytes that a few kilobytes inflate to, and a ``.pth`` member is itself a zip
whose pickle is parsed into Python objects. :class:`ModelZip` checks every member's declared size and
compression ratio when it opens the file, before anything is inflated, and counts the bytes it inflates.
"""

from __future__ import annotations

import io
import json
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

MIB = 2**20
#: Default largest uncompressed size of one member of the file (such as ``policy.pth``).
MAX_MEMBER_BYTES = 256 * MIB
#: Default largest size of what is parsed into Python objects: the JSON ``data`` member and the pickle
#: inside each ``.pth``. Parsing takes tens of times their size in memory.
MAX_DATA_BYTES = 8 * MIB
#: Default largest ratio of a member's uncompressed size to its compressed size.
MAX_COMPRESSION_RATIO = 100.0
# Members up to this size may compress as well as they like: a small JSON of repeated keys does.
_RATIO_FLOOR = MIB
_CHUNK = MIB
# What reading a damaged or unusual zip member raises (encrypted: RuntimeError; unknown method: NotImplementedError).
_ZIP_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, EOFError, RuntimeError, NotImplementedError)


@dataclass(frozen=True)
class ZipLimits:
    """What reading an SB3 model zip may inflate; each limit is named as :func:`~.safe_load.safe_load` takes it.

    :param max_member_bytes: Largest uncompressed size of a member, and of the records of a ``.pth`` together
    :param max_data_bytes: Largest size of the JSON ``data`` member and of the pickle inside each ``.pth``
    :param max_compression_ratio: Largest ratio of uncompressed to compressed size, for members over 1 MiB
    """

    max_member_bytes: int = MAX_MEMBER_BYTES
    max_data_bytes: int = MAX_DATA_BYTES
    max_compression_ratio: float = MAX_COMPRESSION_RATIO

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 1:
                raise ValueError(f"{name} must be a number >= 1, got {value!r}")

    def for_member(self, name: str) -> tuple[str, int]:
        """``(limit name, bytes)`` that bounds the member (or ``.pth`` record) ``name``."""
        parsed = name == "data" or name.endswith(".pkl")
        return ("max_data_bytes", self.max_data_bytes) if parsed else ("max_member_bytes", self.max_member_bytes)


def check_declared(info: zipfile.ZipInfo, member: str, where: str, limits: ZipLimits) -> None:
    """Refuse a zip entry whose declared size or compression ratio is over ``limits``.

    :param info: The entry, as the zip's central directory declares it
    :param member: The name to give it in the message
    :param where: The file the entry is in, for the message
    :param limits: The limits
    :raises ValueError: naming the file, the member and the limit to raise
    """
    limit_name, limit = limits.for_member(info.filename)
    if info.file_size > limit:
        raise ValueError(
            f"{where}: its member {member!r} declares {info.file_size:,} bytes, over {limit_name}={limit:,}; "
            f"pass a larger {limit_name} if you trust the file"
        )
    ratio = info.file_size / max(info.compress_size, 1)
    if info.file_size > _RATIO_FLOOR and ratio > limits.max_compression_ratio:
        raise ValueError(
            f"{where}: its member {member!r} inflates {info.compress_size:,} bytes to {info.file_size:,} "
            f"(ratio {ratio:,.0f}), over max_compression_ratio={limits.max_compression_ratio:g}; "
            "pass a larger max_compression_ratio if you trust the file"
        )


def check_torch_archive(blob: bytes, member: str, where: str, limits: ZipLimits) -> None:
    """Refuse a ``.pth`` that is not in torch's zip format, or whose records declare more than ``limits``.

    torch's older formats allocate the storage sizes their pickle declares before reading any data.

    :param blob: The ``.pth`` member's bytes
    :param member: Its name in the SB3 file
    :param where: The SB3 file, for the message
    :param limits: The limits
    :raises ValueError: naming the file, the member and the limit
    """
    if not blob.startswith(b"PK\x03\x04"):  # torch.load takes the legacy path for anything else
        raise ValueError(
            f"{where}: its {member} is not a torch file in zip format (what torch.save writes since torch 1.6); "
            "the older formats allocate what they declare before reading it"
        )
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as archive:
            records = archive.infolist()
    except _ZIP_ERRORS as error:
        raise ValueError(f"{where}: its {member} is a damaged torch file ({error})") from None
    for record in records:
        check_declared(record, f"{member}/{record.filename}", where, limits)
    total = sum(record.file_size for record in records)
    if total > limits.max_member_bytes:
        raise ValueError(
            f"{where}: the records of its {member} declare {total:,} bytes together, over "
            f"max_member_bytes={limits.max_member_bytes:,}; pass a larger max_member_bytes if you trust the file"
        )


def parse_data(blob: bytes, where: str) -> dict[str, Any]:
    """The JSON object of an SB3 file's ``data`` member.

    :param blob: The member's bytes
    :param where: The file, for the message
    :raises ValueError: naming the file, if ``blob`` is not UTF-8 JSON of an object
    """
    try:
        data = json.loads(blob.decode("utf-8"))
    except UnicodeDecodeError as error:
        raise ValueError(f"{where} is not an SB3 model file: its data is not UTF-8 text ({error})") from None
    except RecursionError:
        raise ValueError(f"{where} is not an SB3 model file: its data nests deeper than JSON parsing follows") from None
    except (ValueError, MemoryError) as error:  # JSONDecodeError, an integer of too many digits
        raise ValueError(f"{where} is not an SB3 model file: its data is not JSON ({error})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{where} is not an SB3 model file (its data is not a JSON object)")
    return data


class ModelZip:
    """An SB3 model file, opened for reading its members one at a time within :class:`ZipLimits`.

    Opening checks every member's declared size and compression ratio; :meth:`read` stops at the limit
    whatever the headers declare. Use it as a context manager.

    :param path: The ``.zip`` file
    :param limits: The limits
    """

    def __init__(self, path: str | Path, limits: ZipLimits | None = None) -> None:
        self.path = path
        self.limits = limits or ZipLimits()
        self._archive: zipfile.ZipFile | None = None

    def __enter__(self) -> ModelZip:
        try:
            self._archive = zipfile.ZipFile(self.path)
        except _ZIP_ERRORS as error:
            raise ValueError(f"{self.path} is not an SB3 model file (not a zip file: {error})") from None
        try:
            for info in self._archive.infolist():
                check_declared(info, info.filename, str(self.path), self.limits)
        except ValueError:
            self._archive.close()
            raise
        return self

    def __exit__(
        self, kind: type[BaseException] | None, error: BaseException | None, trace: TracebackType | None
    ) -> None:
        if self._archive is not None:
            self._archive.close()

    def names(self) -> list[str]:
        """The names of the file's members."""
        assert self._archive is not None, "use ModelZip as a context manager"
        return self._archive.namelist()

    def read(self, name: str) -> bytes:
        """The bytes of member ``name``, read in chunks and refused as soon as they pass the limit.

        :raises ValueError: naming the file and member, if it inflates past its limit or is damaged
        """
        assert self._archive is not None, "use ModelZip as a context manager"
        limit_name, limit = self.limits.for_member(name)
        chunks: list[bytes] = []
        size = 0
        try:
            with self._archive.open(name) as stream:
                while chunk := stream.read(_CHUNK):
                    size += len(chunk)
                    if size > limit:
                        raise ValueError(
                            f"{self.path}: its member {name!r} inflates past {limit_name}={limit:,} bytes; "
                            f"pass a larger {limit_name} if you trust the file"
                        )
                    chunks.append(chunk)
        except _ZIP_ERRORS as error:
            raise ValueError(f"{self.path}: its member {name!r} cannot be read ({error})") from None
        return b"".join(chunks)

    def data(self) -> dict[str, Any]:
        """The ``data`` JSON object (not unpickled); empty when the file has none."""
        return parse_data(self.read("data"), str(self.path)) if "data" in self.names() else {}

    def torch_blob(self, name: str) -> bytes:
        """The bytes of the ``.pth`` member ``name``, after :func:`check_torch_archive`."""
        blob = self.read(name)
        check_torch_archive(blob, name, str(self.path), self.limits)
        return blob
