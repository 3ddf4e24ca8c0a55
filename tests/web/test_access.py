"""The dashboard's address, its command token and its file, and the Host check."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from harvestd.config import parse_config
from harvestd.config.daemon import HttpAddress, parse_http_address
from harvestd.errors import ConfigError
from harvestd.web.access import TokenFile, loopback_host, token_path


@pytest.mark.parametrize(
    ("text", "address", "loopback"),
    [
        ("8080", HttpAddress("127.0.0.1", 8080), True),  # a bare port stays on loopback
        ("127.0.0.1:0", HttpAddress("127.0.0.1", 0), True),
        ("localhost:80", HttpAddress("localhost", 80), True),
        ("[::1]:8080", HttpAddress("::1", 8080), True),
        ("127.0.0.2:9000", HttpAddress("127.0.0.2", 9000), True),
        ("0.0.0.0:8080", HttpAddress("0.0.0.0", 8080), False),
        ("192.168.1.20:8080", HttpAddress("192.168.1.20", 8080), False),
    ],
)
def test_addresses_read_with_loopback_the_default(
    text: str, address: HttpAddress, loopback: bool
) -> None:
    assert parse_http_address(text) == address
    assert address.loopback is loopback


@pytest.mark.parametrize(
    ("text", "complaint"),
    [
        ("robot.local:8080", "the host must be an IP address or localhost"),
        ("::1:8080", "write an IPv6 address in brackets"),
        ("127.0.0.1:65536", "the port must be a number from 0 to 65535"),
        ("127.0.0.1:http", "the port must be a number from 0 to 65535"),
        ("127.0.0.1:８０", "the port must be a number from 0 to 65535"),  # full-width digits
        ("", "the port must be a number"),
    ],
)
def test_bad_addresses_are_refused_naming_what_is_wrong(text: str, complaint: str) -> None:
    with pytest.raises(ValueError, match=complaint):
        parse_http_address(text)


def test_the_config_field_is_checked_and_off_by_default() -> None:
    assert parse_config("").daemon.http_address is None
    on = parse_config("daemon:\n  http: '[::1]:8080'\n").daemon.http_address
    assert on == HttpAddress("::1", 8080)
    assert on.url() == "http://[::1]:8080/"
    with pytest.raises(ConfigError, match=r"daemon\.http: 'robot:1': the host must be"):
        parse_config("daemon:\n  http: robot:1\n")


def test_the_token_file_is_0600_whatever_the_umask_and_only_ours_is_removed(
    tmp_path: Path,
) -> None:
    path = token_path(tmp_path / "run" / "control.sock")
    assert path == tmp_path / "run" / "http.token"
    path.parent.mkdir()
    path.write_text("stale\n")
    os.chmod(path, 0o644)
    old_umask = os.umask(0)
    try:
        token = TokenFile(path)
        token.write()
    finally:
        os.umask(old_umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert path.read_text() == token.token + "\n"
    assert len(token.token) >= 40  # 32 random bytes
    assert sorted(p.name for p in path.parent.iterdir()) == ["http.token"]  # no temporary left
    newer = TokenFile(path)
    newer.write()  # another daemon's token replaced ours
    token.remove()
    assert path.read_text() == newer.token + "\n"
    newer.remove()
    assert not path.exists()


def test_tokens_are_matched_from_a_bearer_header_only() -> None:
    token = TokenFile(Path("unused"))
    assert TokenFile(Path("unused")).token != token.token
    assert token.matches(f"Bearer {token.token}") is True
    assert token.matches(f"bearer  {token.token} ") is True
    assert token.matches("Bearer wrong") is False
    assert token.matches(f"Bearer {token.token}x") is False
    assert token.matches(None) is None
    assert token.matches("Bearer ") is None
    assert token.matches(f"Basic {token.token}") is None


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1:8080", True),
        ("localhost:8080", True),
        ("LOCALHOST", True),
        ("[::1]:8080", True),
        ("127.1.2.3", True),
        ("harvest.example:8080", False),  # a name that may point here (DNS rebinding)
        ("192.168.1.20:8080", False),
        ("[::1", False),
        ("", False),
        (None, False),
    ],
)
def test_the_host_check_takes_loopback_names_only(host: str | None, loopback: bool) -> None:
    assert loopback_host(host) is loopback


def test_the_token_is_never_written_through_a_link_left_in_its_directory(tmp_path: Path) -> None:
    victim = tmp_path / "victim"
    victim.write_text("keep me\n")
    path = tmp_path / "http.token"
    (tmp_path / f".http.token.{os.getpid()}").symlink_to(victim)
    path.symlink_to(victim)
    token = TokenFile(path)
    token.write()
    assert victim.read_text() == "keep me\n"
    assert not path.is_symlink()
    assert path.read_text() == token.token + "\n"
