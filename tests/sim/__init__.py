# Packages (this and tests/sim/metaworld/), so pytest puts the repository root on sys.path, not tests/sim: from there
# the folder tests/sim/metaworld would be found as `import metaworld` in place of the optional Meta-World package.
