from properties.profiles import register

PROFILE = register()


def pytest_report_header(config):
    return f"hypothesis profile: {PROFILE}"
