"""A plug-in module whose import never ends (tests/system/test_user_code.py)."""

while True:
    pass
