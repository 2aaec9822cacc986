// Runs the package's NUnit tests with mono, outside Unity (receivers/unity/test.sh).
// A minimal runner: [TestFixture] classes, [Test] methods, [SetUp]/[TearDown]; an argument
// filters tests by a substring of "Fixture.Method". Not compiled by Unity (folder ends in ~).
using System;
using System.Diagnostics;
using System.Linq;
using System.Reflection;
using NUnit.Framework;

static class Runner
{
    static int Main(string[] args)
    {
        string filter = args.Length > 0 ? args[0] : null;
        int passed = 0, failed = 0, skipped = 0;
        var fixtures = typeof(Facecast.Receiver.Tests.OscBuilder).Assembly.GetTypes()
            .Where(t => t.GetCustomAttributes(typeof(TestFixtureAttribute), false).Length > 0)
            .OrderBy(t => t.Name);
        foreach (Type type in fixtures)
        {
            MethodInfo[] methods = type.GetMethods(BindingFlags.Public | BindingFlags.Instance);
            MethodInfo setUp = methods.FirstOrDefault(m => m.GetCustomAttributes(typeof(SetUpAttribute), false).Length > 0);
            MethodInfo tearDown = methods.FirstOrDefault(m => m.GetCustomAttributes(typeof(TearDownAttribute), false).Length > 0);
            foreach (MethodInfo test in methods.Where(m => m.GetCustomAttributes(typeof(TestAttribute), false).Length > 0).OrderBy(m => m.MetadataToken))
            {
                string name = type.Name + "." + test.Name;
                if (filter != null && name.IndexOf(filter, StringComparison.OrdinalIgnoreCase) < 0) continue;
                var clock = Stopwatch.StartNew();
                Exception error = null;
                try
                {
                    object fixture = Activator.CreateInstance(type);
                    if (setUp != null) setUp.Invoke(fixture, null);
                    try { test.Invoke(fixture, null); }
                    finally { if (tearDown != null) tearDown.Invoke(fixture, null); }
                }
                catch (TargetInvocationException e) { error = e.InnerException; }
                catch (Exception e) { error = e; }
                string ms = clock.ElapsedMilliseconds + " ms";
                if (error == null || error is SuccessException)
                {
                    passed++;
                    Console.WriteLine("ok      {0} ({1})", name, ms);
                }
                else if (error is IgnoreException || error is InconclusiveException)
                {
                    skipped++;
                    Console.WriteLine("skipped {0}: {1}", name, error.Message);
                }
                else
                {
                    failed++;
                    Console.WriteLine("FAILED  {0} ({1})", name, ms);
                    Console.WriteLine("        " + (error is AssertionException ? error.Message.Trim() : error.ToString()).Replace("\n", "\n        "));
                    if (error is AssertionException && error.StackTrace != null)
                        Console.WriteLine("        " + error.StackTrace.Split('\n').FirstOrDefault(l => l.Contains("Facecast.Receiver.Tests")));
                }
            }
        }
        Console.WriteLine();
        Console.WriteLine("{0} passed, {1} failed, {2} skipped", passed, failed, skipped);
        return failed == 0 && passed > 0 ? 0 : 1;
    }
}
