"""The one check of the toolkit's bad-input contract that the command tests share."""

PREFIX = "aoa-compare: error:"


def one_error_line(capsys, *words) -> str:
    """The command's standard error, asserted to be one line that starts with
    ``aoa-compare: error:``, holds no traceback and contains each of ``words``."""
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(PREFIX) and "Traceback" not in err, err
    for word in words:
        assert word in err, err
    return err
