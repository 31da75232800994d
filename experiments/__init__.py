"""The experiment scripts, one experiment each (``planner experiment list``).

In a source checkout they are run as files (``python experiments/<name>.py``); an installed
package ships this folder as the subpackage ``planner.experiments`` (``pyproject.toml``: package-dir).
"""
