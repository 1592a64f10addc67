from rosa.serve.parsing import json_depth


def test_json_depth_ignores_brackets_in_strings():
    assert json_depth(b'{"a": "[[[[[[[[[[[[", "b": "\\\\"}') == 1
    assert json_depth(b'{"a": "\\"[[[[[[[[[["}') == 1
    assert json_depth(b"[" * 1000) == 1000
    assert json_depth(b'{"a": [[[1]]]}') == 4
    # Chunk boundaries inside strings, escapes and bracket runs change nothing.
    text = b'{"a": "x\\\\", "b": "q\\"[[", "c": [[{"d": "]]"}]], "e": [' + b"[" * 50 + b"]" * 51 + b"}"
    assert {json_depth(text, chunk) for chunk in (1, 2, 3, 5, 64, 1 << 20)} == {json_depth(text)}
