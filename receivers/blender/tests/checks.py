"""The tally the Blender-side test scripts share: each check counts as passed or is named as failed."""

failures = []
passed = 0


def check(cond, what):
    global passed
    if cond:
        passed += 1
    else:
        failures.append(what)
        print("FAIL:", what)
